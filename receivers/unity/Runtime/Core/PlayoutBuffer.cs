using System;

namespace Facecast.Receiver
{
    /// <summary>
    /// Jitter buffer on the main thread: plays frames out by their header time, a fixed
    /// <see cref="Delay"/> behind the earliest arrival seen, interpolating between the two
    /// frames around the play time (or holding the earlier one).
    /// <para>
    /// Clock: target offset = min over the last <c>offsetWindow</c> frames of (arrival − frame
    /// time), i.e. the transit of the least-delayed recent frame; play time = now − offset − delay.
    /// The minimum ignores jitter spikes (they only delay frames, which the delay absorbs) and
    /// follows drift and a sender whose own delay changed, once the window has turned over.
    /// The offset in use slews toward the target by at most <see cref="SlewRate"/> (play
    /// speeds up or slows down instead of stepping) and jumps when the two differ by more
    /// than <see cref="ResyncThreshold"/>. Shown frames never go backwards: frames older
    /// than the one shown are released, and one arriving older than it is dropped as late.
    /// </para>
    /// A new stream id restarts the buffer. Single-threaded.
    /// </summary>
    public sealed class PlayoutBuffer
    {
        readonly FaceFrame[] pool;
        readonly FaceFrame[] order;   // the first n are in use, sorted by Time
        int n;
        readonly double[] transit;
        int transitCount, transitNext;
        double offset;          // target: min transit over the window
        double appliedOffset;   // in use: slews toward offset
        bool hasApplied;
        double lastSampleNow;
        bool hasStream;
        long streamKey;
        bool hasShown;
        int shownIndex;
        float shownTime;
        bool holding;

        public PlayoutBuffer(int capacity = 32, double delaySeconds = 2.0 / 30.0, bool interpolate = true, int offsetWindow = 30)
        {
            if (capacity < 2) throw new ArgumentException("capacity must be at least 2", "capacity");
            pool = new FaceFrame[capacity];
            order = new FaceFrame[capacity];
            for (int i = 0; i < capacity; i++) pool[i] = new FaceFrame();
            transit = new double[Math.Max(1, offsetWindow)];
            Delay = delaySeconds;
            Interpolate = interpolate;
        }

        /// <summary>Seconds behind the earliest arrival that frames are shown (e.g. 2–3 frames: 0.067–0.1).</summary>
        public double Delay { get; set; }

        /// <summary>Blend the two frames around the play time (true) or hold the earlier one (false).</summary>
        public bool Interpolate { get; set; }

        /// <summary>
        /// Seconds of offset change per second (0.5: while correcting, play runs at 0.5–1.5×).
        /// facecast's paced sender lowers its own delay by up to a third of a frame per frame
        /// after a stream starts (PROTOCOL §1.1); following at that pace shows every frame
        /// instead of skipping the ones that came early.
        /// </summary>
        public double SlewRate { get; set; } = 0.5;

        /// <summary>Offset errors larger than this (seconds) are corrected at once, not slewed.</summary>
        public double ResyncThreshold { get; set; } = 0.1;

        public int Buffered { get { return n; } }

        // Statistics (main thread).
        public long Pushed { get; private set; }
        /// <summary>Arrived older than the frame already shown (or a repeat of it): dropped.</summary>
        public long Late { get; private set; }
        /// <summary>Buffer full: the oldest waiting frame was dropped.</summary>
        public long Overflow { get; private set; }
        /// <summary>Distinct frames shown (each frame counted once when it first becomes the base).</summary>
        public long Shown { get; private set; }
        /// <summary>Times the play time ran past the newest frame (nothing to interpolate towards: holding).</summary>
        public long Underruns { get; private set; }
        public long StreamResets { get; private set; }
        /// <summary>Play time of the last <see cref="Sample"/>, on the stream's clock (seconds).</summary>
        public double PlayTime { get; private set; }

        /// <summary>Takes a copy of <paramref name="f"/> (its ArrivalTime must be set).</summary>
        public void Push(FaceFrame f)
        {
            long key = f.HasStream ? f.Stream : StreamTracker.NoStreamId;
            if (!hasStream || key != streamKey) Restart(key);
            Pushed++;

            if (hasShown && (f.Time < shownTime || f.Index == shownIndex))
            {
                Late++;
                return;
            }
            int pos = n;
            while (pos > 0 && order[pos - 1].Time > f.Time) pos--;
            if (pos > 0 && order[pos - 1].Index == f.Index)
            {
                Late++;   // a repeat of a waiting frame
                return;
            }
            FaceFrame slot;
            if (n == order.Length)
            {
                Overflow++;
                if (pos == 0) return;   // older than everything waiting in a full buffer
                slot = order[0];
                Array.Copy(order, 1, order, 0, n - 1);
                n--;
                pos--;
            }
            else slot = FreeSlot();
            slot.CopyFrom(f);
            Array.Copy(order, pos, order, pos + 1, n - pos);
            order[pos] = slot;
            n++;

            transit[transitNext] = f.ArrivalTime - f.Time;
            transitNext = (transitNext + 1) % transit.Length;
            if (transitCount < transit.Length) transitCount++;
            offset = double.MaxValue;
            for (int i = 0; i < transitCount; i++) offset = Math.Min(offset, transit[i]);
        }

        /// <summary>
        /// Writes the frame to show at <paramref name="now"/> (receiver clock, seconds) into
        /// <paramref name="output"/>. False while nothing is due yet (then output is untouched).
        /// </summary>
        public bool Sample(double now, FaceFrame output)
        {
            if (n == 0) return false;
            SlewOffset(now);
            double play = now - appliedOffset - Delay;
            int a = -1;
            for (int i = 0; i < n; i++)
            {
                if (order[i].Time <= play) a = i;
                else break;
            }
            if (a < 0)
            {
                if (!hasShown) return false;
                a = 0;   // the play time stepped back (the offset rose): hold the frame shown
            }
            if (a > 0)
            {
                // Frames before the base are past: give their slots back.
                Array.Copy(order, a, order, 0, n - a);
                n -= a;
                a = 0;
            }
            FaceFrame fa = order[0];
            if (play < fa.Time) play = fa.Time;   // holding the frame shown
            PlayTime = play;
            if (!hasShown || fa.Index != shownIndex)
            {
                Shown++;
                hasShown = true;
                shownIndex = fa.Index;
                shownTime = fa.Time;
            }
            if (n > 1)
            {
                holding = false;
                FaceFrame fb = order[1];
                float t = Interpolate ? (float)((play - fa.Time) / (fb.Time - fa.Time)) : 0f;
                if (t > 0f) FrameInterpolation.Lerp(fa, fb, t, output);
                else output.CopyFrom(fa);
            }
            else
            {
                if (!holding && play > fa.Time) Underruns++;
                holding = play > fa.Time;
                output.CopyFrom(fa);
            }
            return true;
        }

        void SlewOffset(double now)
        {
            double error = offset - appliedOffset;
            if (!hasApplied || Math.Abs(error) > ResyncThreshold)
                appliedOffset = offset;
            else
            {
                double step = SlewRate * Math.Max(0, now - lastSampleNow);
                appliedOffset += Math.Max(-step, Math.Min(step, error));
            }
            hasApplied = true;
            lastSampleNow = now;
        }

        /// <summary>Drops every frame and the clock, as for a new stream.</summary>
        public void Clear()
        {
            n = 0;
            transitCount = transitNext = 0;
            hasApplied = false;
            hasShown = false;
            holding = false;
            hasStream = false;
        }

        void Restart(long key)
        {
            if (hasStream) StreamResets++;
            Clear();
            hasStream = true;
            streamKey = key;
        }

        FaceFrame FreeSlot()
        {
            for (int i = 0; i < pool.Length; i++)
            {
                FaceFrame p = pool[i];
                bool used = false;
                for (int j = 0; j < n && !used; j++) used = ReferenceEquals(order[j], p);
                if (!used) return p;
            }
            throw new InvalidOperationException("playout pool exhausted");   // unreachable: n < capacity
        }
    }
}
