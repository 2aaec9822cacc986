using System;
using System.Net;
using System.Net.Sockets;
using System.Threading;

namespace Facecast.Receiver
{
    /// <summary>
    /// The network side: a background thread receives datagrams, parses and assembles them,
    /// and hands completed frames to the consumer through a lock-free ring. Nothing thrown
    /// inside the loop escapes it: bad input and internal errors are counted in <see cref="Stats"/>.
    /// </summary>
    public sealed class UdpFrameReceiver : IDisposable
    {
        readonly ReceiverOptions options;
        readonly ReceiverStats stats = new ReceiverStats();
        readonly SpscRing<FaceFrame> ring;
        readonly FrameAssembler assembler;
        readonly OscPacket packet = new OscPacket();
        readonly FaceFrame completed = new FaceFrame();
        readonly byte[] buffer = new byte[65536];
        Socket socket;
        Thread thread;
        volatile bool running;

        public UdpFrameReceiver(ReceiverOptions options)
        {
            this.options = options;
            ring = new SpscRing<FaceFrame>(options.RingCapacity, () => new FaceFrame());
            assembler = new FrameAssembler(options.Profile, options.Namespace, stats);
        }

        public ReceiverStats Stats { get { return stats; } }

        /// <summary>The port actually bound (differs from the option when it was 0).</summary>
        public int Port { get; private set; }

        public bool IsRunning { get { return running; } }

        /// <summary>Binds the socket (throws SocketException if the port is taken) and starts the thread.</summary>
        public void Start()
        {
            if (running) return;
            var s = new Socket(AddressFamily.InterNetwork, SocketType.Dgram, ProtocolType.Udp);
            try
            {
                // Mono (Unity's runtime on some platforms) sets SO_REUSEADDR by default: then a
                // second receiver on the port binds too and one of them silently gets nothing.
                s.SetSocketOption(SocketOptionLevel.Socket, SocketOptionName.ReuseAddress, false);
                s.ReceiveBufferSize = options.SocketBufferBytes;
                // Wakes the loop regularly so Stop() never waits on a silent port.
                s.ReceiveTimeout = 200;
                s.Bind(new IPEndPoint(IPAddress.Parse(options.BindAddress), options.Port));
            }
            catch
            {
                s.Close();
                throw;
            }
            socket = s;
            Port = ((IPEndPoint)s.LocalEndPoint).Port;
            running = true;
            thread = new Thread(Loop) { IsBackground = true, Name = "facecast receiver" };
            thread.Start();
        }

        /// <summary>Stops the thread and closes the socket. Safe to call twice.</summary>
        public void Stop()
        {
            if (!running && thread == null) return;
            running = false;
            Socket s = socket;
            socket = null;
            if (s != null) s.Close();   // unblocks Receive at once
            if (thread != null && !thread.Join(1000))
                thread.Interrupt();
            thread = null;
        }

        public void Dispose() { Stop(); }

        /// <summary>
        /// Consumer (one thread, e.g. Unity's main thread): copies the oldest completed frame
        /// into <paramref name="into"/>. False when none is waiting.
        /// </summary>
        public bool TryRead(FaceFrame into)
        {
            FaceFrame f = ring.TryBeginRead();
            if (f == null) return false;
            into.CopyFrom(f);
            ring.EndRead();
            return true;
        }

        /// <summary>
        /// Feeds one datagram as if received: the loop's body. Call it yourself only while the
        /// receiver is not started (tests, replaying a capture): the ring has one producer.
        /// </summary>
        public void Process(byte[] data, int length, double arrival)
        {
            stats.CountDatagram(length);
            try
            {
                string detail;
                OscError e = OscParser.Parse(data, 0, length, packet, out detail);
                if (e != OscError.None)
                {
                    stats.CountReject(RejectReason.NotOsc, e + ": " + detail);
                    return;
                }
                if (assembler.Accept(packet, arrival, completed) != AssemblyResult.Complete) return;
                FaceFrame slot = ring.TryBeginWrite();
                if (slot == null)
                {
                    stats.CountRingOverflow();
                    return;
                }
                slot.CopyFrom(completed);
                ring.EndWrite();
            }
            catch (Exception ex)
            {
                stats.CountReject(RejectReason.InternalError, ex.GetType().Name + ": " + ex.Message);
            }
        }

        void Loop()
        {
            while (running)
            {
                Socket s = socket;
                if (s == null) break;
                int n;
                try
                {
                    n = s.Receive(buffer, 0, buffer.Length, SocketFlags.None);
                }
                catch (SocketException ex)
                {
                    // Timeout: check `running`. ConnectionReset: Windows reports an earlier
                    // ICMP "port unreachable" this way; the socket is still fine.
                    if (ex.SocketErrorCode == SocketError.TimedOut || ex.SocketErrorCode == SocketError.WouldBlock ||
                        ex.SocketErrorCode == SocketError.ConnectionReset || ex.SocketErrorCode == SocketError.MessageSize)
                        continue;
                    if (running) stats.CountReject(RejectReason.InternalError, "socket: " + ex.SocketErrorCode);
                    if (!running) break;
                    Thread.Sleep(10);
                    continue;
                }
                catch (ObjectDisposedException)
                {
                    break;   // Stop() closed the socket
                }
                catch (ThreadInterruptedException)
                {
                    break;
                }
                Process(buffer, n, MonotonicClock.Now);
            }
        }
    }
}
