using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.IO;
using System.Threading;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    /// <summary>
    /// The real sender against this receiver: every frame must arrive and equal the sender's
    /// own recording of the run (float32 bit for bit where nothing is converted).
    /// </summary>
    [TestFixture]
    public class EndToEndTests
    {
        static void AssertArkitExact(FacecastRun run, string label)
        {
            run.AssertComplete(label);
            int bad = 0;
            for (int i = 0; i < run.Frames.Count; i++)
            {
                Assert.AreEqual(FaceFrame.AllWeights, run.Frames[i].WeightMask, "all 52 shapes in frame " + i);
                bad += FacecastRun.BitMismatches(run.Recording.Frames[i].Arkit, run.Frames[i].Weights, 52);
            }
            Console.WriteLine("    {0}: {1} of {2} ARKit weights differ from the recording (float32 bits)", label, bad, run.Frames.Count * 52);
            Assert.AreEqual(0, bad);
        }

        [Test]
        public void ArkitArrayBundled()
        {
            AssertArkitExact(FacecastRun.Start(FacecastProfile.Arkit, "arkit", ""), "arkit array bundled");
        }

        [Test]
        public void ArkitArrayUnbundled()
        {
            AssertArkitExact(FacecastRun.Start(FacecastProfile.Arkit, "arkit", "--packing unbundled"), "arkit array unbundled");
        }

        [Test]
        public void ArkitPerShape()
        {
            FacecastRun run = FacecastRun.Start(FacecastProfile.Arkit, "arkit", "--arkit-mode per-shape");
            AssertArkitExact(run, "arkit per-shape");
            Assert.Greater(run.Stats.Datagrams, run.Frames.Count, "52 messages per frame need several datagrams");
        }

        [Test]
        public void ArkitPerShapePerfectSyncNamesUnbundled()
        {
            AssertArkitExact(FacecastRun.Start(FacecastProfile.Arkit, "arkit", "--arkit-mode per-shape --names perfect-sync --packing unbundled"),
                "arkit per-shape perfect-sync unbundled");
        }

        [Test]
        public void FlameProfileNeckAndJaw()
        {
            FacecastRun run = FacecastRun.Start(FacecastProfile.Flame, "flame", "");
            AssertArkitExact(run, "flame");
            int bad = 0;
            for (int i = 0; i < run.Frames.Count; i++)
            {
                FaceFrame f = run.Frames[i];
                Assert.IsTrue(f.Has(FrameFields.Neck | FrameFields.Jaw), "frame " + i);
                bad += FacecastRun.BitMismatches(run.Recording.Frames[i].Neck, new[] { f.Neck.X, f.Neck.Y, f.Neck.Z }, 3);
                bad += FacecastRun.BitMismatches(run.Recording.Frames[i].Jaw, new[] { f.Jaw.X, f.Jaw.Y, f.Jaw.Z }, 3);
            }
            Assert.AreEqual(0, bad, "neck/jaw values");
        }

        static void AssertVmc(FacecastRun run, string label)
        {
            AssertArkitExact(run, label);
            double maxAngle = 0;
            for (int i = 0; i < run.Frames.Count; i++)
            {
                FaceFrame f = run.Frames[i];
                Assert.IsTrue(f.Has(FrameFields.Apply | FrameFields.HeadBone | FrameFields.NeckBone), "frame " + i);
                float[] n = run.Recording.Frames[i].Neck;
                // The sender converted FLAME neck → Unity Head; ours must agree (PROTOCOL §6).
                Quat expected = FlameToUnity.Rotation(new Vec3(n[0], n[1], n[2]));
                maxAngle = Math.Max(maxAngle, Quat.Angle(expected, f.HeadBone));
                // No FLAME global in this model's layout: Neck is identity.
                Assert.Less(Quat.Angle(Quat.Identity, f.NeckBone), 1e-6f);
            }
            Console.WriteLine("    {0}: Head bone vs FLAME neck converted here: max {1:E2} rad apart", label, maxAngle);
            Assert.Less(maxAngle, 1e-5);
        }

        [Test]
        public void VmcBundled()
        {
            FacecastRun run = FacecastRun.Start(FacecastProfile.Vmc, "vmc", "");
            AssertVmc(run, "vmc bundled");
            Assert.AreEqual(2 * run.Frames.Count, run.Stats.Datagrams, "two bundles per frame at 1472 bytes");
        }

        [Test]
        public void VmcUnbundled()
        {
            AssertVmc(FacecastRun.Start(FacecastProfile.Vmc, "vmc", "--packing unbundled"), "vmc unbundled");
        }

        [Test]
        public void VmcSmallestDatagrams()
        {
            FacecastRun run = FacecastRun.Start(FacecastProfile.Vmc, "vmc", "--max-datagram 576");
            AssertVmc(run, "vmc 576-byte datagrams");
            Assert.GreaterOrEqual(run.Stats.Datagrams, 5 * run.Frames.Count);
        }

        /// <summary>Two runs in a row are two streams; each run's frames arrive whole, none mixed.</summary>
        [Test]
        public void ConsecutiveRunsAreSeparateStreams()
        {
            FacecastRun run = FacecastRun.Start(FacecastProfile.Arkit, "arkit", "", 2);
            int n = run.Recording.Frames.Count;
            Console.WriteLine("    two runs: {0} frames, {1} streams, {2} rejected", run.Frames.Count, run.Stats.Streams, run.Stats.RejectedTotal);
            Assert.AreEqual(2, run.Stats.Streams);
            Assert.AreEqual(2 * n, run.Frames.Count);
            Assert.AreNotEqual(run.Frames[0].Stream, run.Frames[n].Stream);
            for (int i = 0; i < 2 * n; i++) Assert.AreEqual(i % n, run.Frames[i].Index);
            Assert.AreEqual(0, run.Stats.RejectedTotal);
        }

        /// <summary>
        /// A paced (real-time) run through the whole main-thread path, sampled at 60 Hz like a
        /// game: receiver thread → ring → playout buffer (2-frame delay) → shown frame.
        /// </summary>
        [Test]
        public void PacedStreamThroughPlayout()
        {
            string bin = FacecastRun.Binary, audio = FacecastRun.Audio;
            var opts = new ReceiverOptions { Port = 0, BindAddress = "127.0.0.1", Profile = FacecastProfile.Arkit };
            string record = Path.Combine(Path.GetTempPath(), "facecast-unity-paced-" + Guid.NewGuid().ToString("N") + ".json");
            var shownAt = new Dictionary<int, double>();
            var arrivedAt = new Dictionary<int, double>();
            using (var player = new FacecastStreamPlayer(opts, 2 / 30.0, true))
            {
                player.Start();
                var psi = new ProcessStartInfo(bin, "stream \"" + audio + "\" --to arkit@127.0.0.1:" + player.Receiver.Port +
                    " -q --record \"" + record + "\"")
                {
                    UseShellExecute = false,
                    RedirectStandardError = true,
                    RedirectStandardOutput = true,
                };
                using (Process p = Process.Start(psi))
                {
                    p.ErrorDataReceived += (s, e) => { };
                    p.OutputDataReceived += (s, e) => { };
                    p.BeginErrorReadLine();
                    p.BeginOutputReadLine();
                    var tick = Stopwatch.StartNew();
                    long ticks = 0;
                    double idleSince = -1;
                    long lastCount = 0;
                    while (true)
                    {
                        // A 60 Hz "game loop".
                        ticks++;
                        double wait = ticks / 60.0 - tick.Elapsed.TotalSeconds;
                        if (wait > 0) Thread.Sleep(TimeSpan.FromSeconds(wait));
                        double now = MonotonicClock.Now;
                        if (player.Update(now))
                        {
                            int idx = player.Current.Index;
                            if (!shownAt.ContainsKey(idx)) shownAt[idx] = now;
                            if (!arrivedAt.ContainsKey(idx)) arrivedAt[idx] = player.Current.ArrivalTime;
                        }
                        long count = player.Playout.Pushed;
                        if (count != lastCount) { lastCount = count; idleSince = now; }
                        if (p.HasExited && idleSince > 0 && now - idleSince > 0.5) break;
                        if (tick.Elapsed.TotalSeconds > 60) Assert.Fail("paced run took over a minute");
                    }
                    Assert.AreEqual(0, p.ExitCode);
                }
                PlayoutBuffer pb = player.Playout;
                var lat = new List<double>();
                foreach (var kv in shownAt) lat.Add((kv.Value - arrivedAt[kv.Key]) * 1000);
                lat.Sort();
                Console.WriteLine("    paced: received {0} frames ({1} datagrams), shown {2} distinct at 60 Hz, late {3}, underruns {4}, " +
                    "arrival→shown p50 {5:F1} ms, p95 {6:F1} ms; rejected {7}",
                    player.Receiver.Stats.Frames, player.Receiver.Stats.Datagrams, pb.Shown, pb.Late, pb.Underruns,
                    lat[lat.Count / 2], lat[(int)(lat.Count * 0.95)], player.Receiver.Stats.RejectedTotal);
                int expected = Recording.Load(record).Frames.Count;
                File.Delete(record);
                Assert.AreEqual(expected, player.Receiver.Stats.Frames, "every frame of the recording arrived");
                Assert.AreEqual(0, player.Receiver.Stats.RejectedTotal);
                Assert.GreaterOrEqual(pb.Shown, expected - 10, "nearly every frame is shown (a 60 Hz loop may step over one after a jitter spike)");
                Assert.LessOrEqual(pb.Late, 5);
            }
        }
    }
}
