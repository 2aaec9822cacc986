using System.Diagnostics;
using System.Net.Sockets;
using System.Threading;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class UdpFrameReceiverTests
    {
        static ReceiverOptions Loopback(int port = 0)
        {
            return new ReceiverOptions { Port = port, BindAddress = "127.0.0.1", Profile = FacecastProfile.Arkit };
        }

        /// <summary>Whatever arrives, the loop body counts it and never throws.</summary>
        [Test]
        public void GarbageIsCountedNeverThrown()
        {
            var r = new UdpFrameReceiver(Loopback());
            var rng = new System.Random(99);
            byte[] valid = OscBuilder.ArkitFrame(1, 1, 0.5f);
            const int N = 20000;
            for (int k = 0; k < N; k++)
            {
                byte[] d = (byte[])valid.Clone();
                int flips = 1 + rng.Next(4);
                for (int j = 0; j < flips; j++) d[rng.Next(d.Length)] = (byte)rng.Next(256);
                int len = rng.Next(2) == 0 ? d.Length : rng.Next(d.Length + 1);
                r.Process(d, len, 0);
            }
            ReceiverStats s = r.Stats;
            System.Console.WriteLine("    garbage: {0} datagrams, {1} rejected (not OSC {2}, bad header {3}, non-finite {4}), {5} frames",
                s.Datagrams, s.RejectedTotal, s.Rejected(RejectReason.NotOsc), s.Rejected(RejectReason.BadHeader),
                s.Rejected(RejectReason.NonFinite), s.Frames);
            Assert.AreEqual(N, s.Datagrams);
            Assert.AreEqual(0, s.Rejected(RejectReason.InternalError), s.LastReject);
            Assert.Greater(s.RejectedTotal, N / 2);
            // Still working.
            var f = new FaceFrame();
            while (r.TryRead(f)) { }
            r.Process(OscBuilder.ArkitFrame(1000, 12345, 0.5f), OscBuilder.ArkitFrame(1000, 12345, 0.5f).Length, 0);
            Assert.IsTrue(r.TryRead(f));
            Assert.AreEqual(1000, f.Index);
        }

        [Test]
        public void ReceivesOverUdpAndStopsPromptly()
        {
            var r = new UdpFrameReceiver(Loopback());
            r.Start();
            int port = r.Port;
            Assert.Greater(port, 0);
            using (var client = new UdpClient())
            {
                for (int k = 0; k < 3; k++)
                {
                    byte[] d = OscBuilder.ArkitFrame(k, 5, k);
                    client.Send(d, d.Length, "127.0.0.1", port);
                }
            }
            var f = new FaceFrame();
            int got = 0;
            var clock = Stopwatch.StartNew();
            while (got < 3 && clock.ElapsedMilliseconds < 5000)
            {
                if (r.TryRead(f)) { Assert.AreEqual(got, f.Index); got++; }
                else Thread.Sleep(1);
            }
            Assert.AreEqual(3, got);
            Assert.Greater(f.ArrivalTime, 0);

            clock.Restart();
            r.Stop();
            long stopMs = clock.ElapsedMilliseconds;
            System.Console.WriteLine("    udp: 3/3 frames over loopback, Stop() took {0} ms", stopMs);
            Assert.Less(stopMs, 1000);
            Assert.IsFalse(r.IsRunning);
            r.Stop();   // twice is fine (OnDisable after a failed OnEnable)

            // The port is free again, as after leaving Play mode.
            using (var again = new UdpFrameReceiver(Loopback(port)))
            {
                again.Start();
                Assert.AreEqual(port, again.Port);
            }
        }

        /// <summary>Cost of the network thread's work per frame (parse + assemble + ring), VMC's 57 messages.</summary>
        [Test]
        public void ProcessingCostPerFrame()
        {
            var r = new UdpFrameReceiver(new ReceiverOptions { Profile = FacecastProfile.Vmc });
            var f = new FaceFrame();
            const int N = 20000;
            var parts = new byte[N][][];
            for (int k = 0; k < N; k++)
            {
                string h = FrameContentDecoder.VmcHeaderAddress;
                var first = new System.Collections.Generic.List<byte[]> { OscBuilder.Header(h, k, k / 30f, 0, 2, 30, 1),
                    OscBuilder.Message("/VMC/Ext/OK", 1), OscBuilder.Message("/VMC/Ext/T", k / 30f),
                    OscBuilder.Message("/VMC/Ext/Bone/Pos", "Neck", 0f, 0.1f, 0f, 0f, 0f, 0f, 1f),
                    OscBuilder.Message("/VMC/Ext/Bone/Pos", "Head", 0f, 0.08f, 0f, 0f, 0f, 0f, 1f) };
                var second = new System.Collections.Generic.List<byte[]> { OscBuilder.Header(h, k, k / 30f, 1, 2, 27, 1) };
                for (int i = 0; i < 52; i++)
                    (i < 26 ? first : second).Add(OscBuilder.Message("/VMC/Ext/Blend/Val", ArkitNames.PerfectSyncName(i), 0.5f));
                second.Add(OscBuilder.Message("/VMC/Ext/Blend/Apply"));
                parts[k] = new[] { OscBuilder.Bundle(1, first.ToArray()), OscBuilder.Bundle(1, second.ToArray()) };
            }
            for (int k = 0; k < 100; k++) { r.Process(parts[k][0], parts[k][0].Length, 0); r.Process(parts[k][1], parts[k][1].Length, 0); r.TryRead(f); }
            long heap0 = System.GC.GetTotalMemory(false);
            var clock = Stopwatch.StartNew();
            for (int k = 100; k < N; k++)
            {
                r.Process(parts[k][0], parts[k][0].Length, 0);
                r.Process(parts[k][1], parts[k][1].Length, 0);
                r.TryRead(f);
            }
            double us = clock.Elapsed.TotalMilliseconds * 1000 / (N - 100);
            double bytes = (System.GC.GetTotalMemory(false) - heap0) / (double)(N - 100);
            System.Console.WriteLine("    cost: {0:F1} µs and {1:F0} bytes of garbage per VMC frame (2 datagrams, 57 messages)", us, bytes);
            Assert.AreEqual(N, r.Stats.Frames);
            Assert.AreEqual(0, r.Stats.RejectedTotal, r.Stats.LastReject);
            Assert.Less(us, 5000, "a frame must cost far less than its 33 ms");
        }

        [Test]
        public void TakenPortThrowsAtStart()
        {
            using (var first = new UdpFrameReceiver(Loopback()))
            {
                first.Start();
                var second = new UdpFrameReceiver(Loopback(first.Port));
                Assert.Throws<SocketException>(() => second.Start());
                Assert.IsFalse(second.IsRunning);
            }
        }
    }
}
