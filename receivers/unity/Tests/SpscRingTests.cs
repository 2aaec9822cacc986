using System.Threading;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class SpscRingTests
    {
        [Test]
        public void FillsDrainsAndRefusesWhenFull()
        {
            var ring = new SpscRing<FaceFrame>(4, () => new FaceFrame());
            for (int i = 0; i < 4; i++)
            {
                FaceFrame s = ring.TryBeginWrite();
                Assert.IsNotNull(s);
                s.Index = i;
                ring.EndWrite();
            }
            Assert.IsNull(ring.TryBeginWrite(), "full");
            Assert.AreEqual(4, ring.Count);
            for (int i = 0; i < 4; i++)
            {
                FaceFrame r = ring.TryBeginRead();
                Assert.AreEqual(i, r.Index);
                ring.EndRead();
            }
            Assert.IsNull(ring.TryBeginRead(), "empty");
            Assert.IsNotNull(ring.TryBeginWrite(), "space again");
        }

        [Test]
        public void CapacityMustBeAPowerOfTwo()
        {
            Assert.Throws<System.ArgumentException>(() => new SpscRing<FaceFrame>(6, () => new FaceFrame()));
        }

        /// <summary>
        /// Two real threads: the producer writes frames whose every field encodes its sequence
        /// number; the consumer checks order and that no frame is half-written. A small ring
        /// keeps both sides wrapping and colliding constantly.
        /// </summary>
        [Test]
        public void TwoThreadsHandOverInOrderWithoutTearing()
        {
            const int N = 200000;
            var ring = new SpscRing<FaceFrame>(8, () => new FaceFrame());
            int refusedWhenFull = 0;
            var producer = new Thread(() =>
            {
                for (int i = 0; i < N; i++)
                {
                    FaceFrame s;
                    while ((s = ring.TryBeginWrite()) == null)
                    {
                        refusedWhenFull++;
                        Thread.Yield();
                    }
                    s.Index = i;
                    s.Time = i;
                    for (int k = 0; k < 52; k++) s.Weights[k] = i + k;
                    s.Global = new Vec3(i, i, i);
                    s.Stream = i;
                    ring.EndWrite();
                }
            });
            int received = 0, torn = 0, outOfOrder = 0;
            producer.Start();
            var deadline = System.Diagnostics.Stopwatch.StartNew();
            while (received < N && deadline.ElapsedMilliseconds < 60000)
            {
                FaceFrame r = ring.TryBeginRead();
                if (r == null) { Thread.Yield(); continue; }
                if (r.Index != received) outOfOrder++;
                bool ok = r.Time == r.Index && r.Stream == r.Index && r.Global.Z == r.Index;
                for (int k = 0; k < 52 && ok; k++) ok = r.Weights[k] == (float)(r.Index + k);
                if (!ok) torn++;
                received++;
                ring.EndRead();
            }
            producer.Join();
            System.Console.WriteLine("    ring: {0} frames across threads, {1} producer waits on a full ring, {2} torn, {3} out of order",
                received, refusedWhenFull, torn, outOfOrder);
            Assert.AreEqual(N, received);
            Assert.AreEqual(0, torn);
            Assert.AreEqual(0, outOfOrder);
        }
    }
}
