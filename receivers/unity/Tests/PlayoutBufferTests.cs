using System;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class PlayoutBufferTests
    {
        const double Fps = 30.0;

        static FaceFrame Frame(int index, double arrival, int stream = 1)
        {
            var f = new FaceFrame { Index = index, Time = (float)(index / Fps), Stream = stream, HasStream = true, ArrivalTime = arrival };
            for (int i = 0; i < 52; i++) f.SetWeight(i, index);   // weight = index: easy to check blends
            f.Neck = new Vec3(0, index * 0.01f, 0);
            f.Fields = FrameFields.Neck;
            return f;
        }

        /// <summary>
        /// A paced stream with up to 15 ms of arrival jitter, played at 60 Hz with a delay of
        /// two frames: every frame shown once, in order, nothing late, blends on the time line.
        /// </summary>
        [Test]
        public void JitteredStreamPlaysEveryFrameInOrder()
        {
            var rng = new Random(7);
            var buf = new PlayoutBuffer(32, 2 / Fps, true);
            var output = new FaceFrame();
            const int N = 300;
            var arrivals = new double[N];
            for (int k = 0; k < N; k++) arrivals[k] = 100 + k / Fps + 0.005 + rng.NextDouble() * 0.015;
            int next = 0, lastBase = -1;
            double maxBlendError = 0;
            double firstShown = -1;
            for (double now = 100; now < 100 + N / Fps + 0.3; now += 1 / 60.0)
            {
                while (next < N && arrivals[next] <= now) buf.Push(Frame(next, arrivals[next++]));
                if (!buf.Sample(now, output)) continue;
                if (firstShown < 0) firstShown = now;
                Assert.GreaterOrEqual(output.Index, lastBase, "shown frames never go backwards");
                lastBase = output.Index;
                if (output.Index < N - 1)
                {
                    // Weight = index, so the blend must sit on the play time's frame position.
                    double expected = Math.Max(0, buf.PlayTime * Fps);
                    maxBlendError = Math.Max(maxBlendError, Math.Abs(output.Weights[0] - expected));
                }
            }
            Console.WriteLine("    playout: shown {0}/{1}, late {2}, underruns {3}, first frame shown {4:F1} ms after arrival, max blend error {5:E1}",
                buf.Shown, N, buf.Late, buf.Underruns, (firstShown - arrivals[0]) * 1000, maxBlendError);
            Assert.AreEqual(N, buf.Shown);
            Assert.AreEqual(0, buf.Late);
            Assert.AreEqual(1, buf.Underruns, "only at the end of the stream");
            Assert.AreEqual(N - 1, lastBase);
            Assert.Less(maxBlendError, 1e-3);
            Assert.GreaterOrEqual(firstShown - arrivals[0], 2 / Fps - 1e-9, "the first frame waits for the delay");
            Assert.Less(firstShown - arrivals[0], 2 / Fps + 1 / 60.0 + 1e-9);
        }

        [Test]
        public void HoldModeShowsWholeFrames()
        {
            var buf = new PlayoutBuffer(8, 0.05, false);
            var output = new FaceFrame();
            for (int k = 0; k < 4; k++) buf.Push(Frame(k, 10 + k / Fps));
            Assert.IsFalse(buf.Sample(10.0, output), "nothing is due before the delay");
            Assert.IsTrue(buf.Sample(10.05 + 1.5 / Fps, output));
            Assert.AreEqual(1, output.Index);
            Assert.AreEqual(1f, output.Weights[3]);
            Assert.AreEqual(0.01f, output.Neck.Y);
        }

        [Test]
        public void InterpolatesRotations()
        {
            var buf = new PlayoutBuffer(8, 0, true);
            var output = new FaceFrame();
            buf.Push(Frame(0, 5));
            buf.Push(Frame(10, 5 + 10 / Fps));
            Assert.IsTrue(buf.Sample(5 + 5 / Fps, output));
            Assert.AreEqual(5f, output.Weights[0], 1e-4);
            Assert.AreEqual(0.05f, output.Neck.Y, 1e-5);
        }

        [Test]
        public void LateAndRepeatedFramesAreDropped()
        {
            var buf = new PlayoutBuffer(8, 0, false);
            var output = new FaceFrame();
            for (int k = 0; k <= 5; k++) buf.Push(Frame(k, 1 + k / Fps));
            Assert.IsTrue(buf.Sample(1 + 4 / Fps + 0.001, output));
            Assert.AreEqual(4, output.Index);
            buf.Push(Frame(2, 1.5));     // older than the frame shown
            buf.Push(Frame(4, 1.5));     // the frame shown, again
            buf.Push(Frame(5, 1.5));     // waiting already
            Assert.AreEqual(3, buf.Late);
            Assert.IsTrue(buf.Sample(1 + 5 / Fps + 0.001, output));
            Assert.AreEqual(5, output.Index);
        }

        [Test]
        public void NewStreamRestartsTheBuffer()
        {
            var buf = new PlayoutBuffer(8, 0, false);
            var output = new FaceFrame();
            for (int k = 100; k < 104; k++) buf.Push(Frame(k, 1 + (k - 100) / Fps));
            buf.Sample(1 + 3 / Fps + 0.001, output);
            Assert.AreEqual(103, output.Index);
            // A new run starts again at 0 with a new id: not late, a fresh clock.
            buf.Push(Frame(0, 3, 2));
            Assert.AreEqual(0, buf.Late);
            Assert.AreEqual(1, buf.StreamResets);
            Assert.IsTrue(buf.Sample(3, output));
            Assert.AreEqual(0, output.Index);
            Assert.AreEqual(2, output.Stream);
        }

        [Test]
        public void FullBufferDropsTheOldest()
        {
            var buf = new PlayoutBuffer(4, 0, false);
            var output = new FaceFrame();
            for (int k = 0; k < 6; k++) buf.Push(Frame(k, 1 + k / Fps));
            Assert.AreEqual(2, buf.Overflow);
            Assert.AreEqual(4, buf.Buffered);
            Assert.IsTrue(buf.Sample(1 + 2.5 / Fps, output));
            Assert.AreEqual(2, output.Index, "frames 0 and 1 were dropped");
        }

        [Test]
        public void OutOfOrderArrivalIsSorted()
        {
            var buf = new PlayoutBuffer(8, 0, false);
            var output = new FaceFrame();
            buf.Push(Frame(0, 1));
            buf.Push(Frame(2, 1 + 2 / Fps));
            buf.Push(Frame(1, 1 + 2 / Fps));
            Assert.IsTrue(buf.Sample(1 + 1 / Fps + 0.001, output));
            Assert.AreEqual(1, output.Index);
        }

        /// <summary>
        /// facecast's paced sender starts with a high delay and lowers it by up to a third of a
        /// frame per frame (frames 22 ms apart) until it settles: every frame is still shown.
        /// </summary>
        [Test]
        public void SenderSettlingAfterStartShowsEveryFrame()
        {
            var buf = new PlayoutBuffer(32, 2 / Fps, true);
            var output = new FaceFrame();
            const int N = 150;
            var arrivals = new double[N];
            arrivals[0] = 10.3;   // 300 ms of start-up delay, then 22 ms steps until it reaches 30 ms
            for (int k = 1; k < N; k++)
                arrivals[k] = Math.Max(arrivals[k - 1] + (2.0 / 3.0) / Fps, 10 + k / Fps + 0.03);
            int next = 0, lastBase = -1;
            for (double now = 10; now < 10 + N / Fps + 0.5; now += 1 / 60.0)
            {
                while (next < N && arrivals[next] <= now) buf.Push(Frame(next, arrivals[next++]));
                if (!buf.Sample(now, output)) continue;
                Assert.GreaterOrEqual(output.Index, lastBase);
                lastBase = output.Index;
            }
            Console.WriteLine("    sender settling: shown {0}/{1}, late {2}, underruns {3}", buf.Shown, N, buf.Late, buf.Underruns);
            Assert.AreEqual(N, buf.Shown);
            Assert.AreEqual(0, buf.Late);
        }

        /// <summary>The sender's delay rises by 200 ms for good: a short hold, then steady play, never backwards.</summary>
        [Test]
        public void SenderDelayStepIsFollowed()
        {
            var buf = new PlayoutBuffer(32, 2 / Fps, true);
            var output = new FaceFrame();
            int next = 0, lastBase = -1;
            Func<int, double> arrival = k => 10 + k / Fps + (k >= 60 ? 0.2 : 0.0);
            for (double now = 10; now < 10 + 200 / Fps; now += 1 / 60.0)
            {
                while (next < 200 && arrival(next) <= now) buf.Push(Frame(next, arrival(next++)));
                if (!buf.Sample(now, output)) continue;
                Assert.GreaterOrEqual(output.Index, lastBase);
                lastBase = output.Index;
            }
            Console.WriteLine("    delay step: shown {0}/200, late {1}, underruns {2}", buf.Shown, buf.Late, buf.Underruns);
            Assert.Greater(buf.Shown, 190);
            Assert.AreEqual(0, buf.Late);
        }
    }
}
