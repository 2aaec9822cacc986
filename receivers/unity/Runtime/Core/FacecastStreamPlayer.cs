using System;

namespace Facecast.Receiver
{
    /// <summary>
    /// Main-thread facade: drains the receiver's ring into the playout buffer and samples the
    /// frame to show now. This is everything FacecastReceiver's Update does, minus applying.
    /// </summary>
    public sealed class FacecastStreamPlayer : IDisposable
    {
        readonly UdpFrameReceiver receiver;
        readonly PlayoutBuffer playout;
        readonly FaceFrame incoming = new FaceFrame();
        readonly FaceFrame current = new FaceFrame();

        public FacecastStreamPlayer(ReceiverOptions options, double delaySeconds, bool interpolate)
        {
            receiver = new UdpFrameReceiver(options);
            playout = new PlayoutBuffer(32, delaySeconds, interpolate);
        }

        public UdpFrameReceiver Receiver { get { return receiver; } }
        public PlayoutBuffer Playout { get { return playout; } }

        /// <summary>The frame of the last successful <see cref="Update"/>.</summary>
        public FaceFrame Current { get { return current; } }

        public bool HasFrame { get; private set; }

        public void Start() { receiver.Start(); }
        public void Stop() { receiver.Stop(); }
        public void Dispose() { receiver.Stop(); }

        /// <summary>Moves received frames into the buffer; true if <see cref="Current"/> holds a frame to show.</summary>
        public bool Update(double now)
        {
            while (receiver.TryRead(incoming)) playout.Push(incoming);
            if (playout.Sample(now, current)) HasFrame = true;
            return HasFrame;
        }

        public bool Update() { return Update(MonotonicClock.Now); }
    }
}
