using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.IO;
using System.Threading;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    /// <summary>
    /// Runs the real facecast binary against a <see cref="UdpFrameReceiver"/> on a free loopback
    /// port and collects every frame it completes. Needs FACECAST_BIN (the binary) and
    /// FACECAST_AUDIO (a speech file); tests are ignored without them (e.g. inside Unity).
    /// </summary>
    public sealed class FacecastRun
    {
        public readonly List<FaceFrame> Frames = new List<FaceFrame>();
        public ReceiverStats Stats;
        public Recording Recording;
        public double Seconds;

        public static string Binary
        {
            get
            {
                string bin = Environment.GetEnvironmentVariable("FACECAST_BIN");
                if (string.IsNullOrEmpty(bin) || !File.Exists(bin)) Assert.Ignore("FACECAST_BIN is not set to the facecast binary");
                return bin;
            }
        }

        public static string Audio
        {
            get
            {
                string a = Environment.GetEnvironmentVariable("FACECAST_AUDIO");
                if (string.IsNullOrEmpty(a) || !File.Exists(a)) Assert.Ignore("FACECAST_AUDIO is not set to a speech file");
                return a;
            }
        }

        /// <summary>
        /// <paramref name="runs"/> consecutive `facecast stream` runs to one receiver
        /// (each run is a new stream), all with `--fast`.
        /// </summary>
        public static FacecastRun Start(FacecastProfile profile, string destProfile, string extraArgs, int runs = 1)
        {
            string bin = Binary, audio = Audio;
            var run = new FacecastRun();
            var opts = new ReceiverOptions
            {
                Port = 0,
                BindAddress = "127.0.0.1",
                Profile = profile,
                RingCapacity = 1024,   // the test drains in a loop; a stall must not hide frames
            };
            string record = Path.Combine(Path.GetTempPath(), "facecast-unity-" + Guid.NewGuid().ToString("N") + ".json");
            var clock = Stopwatch.StartNew();
            using (var receiver = new UdpFrameReceiver(opts))
            {
                receiver.Start();
                var frame = new FaceFrame();
                for (int r = 0; r < runs; r++)
                {
                    string args = "stream \"" + audio + "\" --to " + destProfile + "@127.0.0.1:" + receiver.Port +
                        " --fast -q --record \"" + record + "\" " + extraArgs;
                    var psi = new ProcessStartInfo(bin, args)
                    {
                        UseShellExecute = false,
                        RedirectStandardOutput = true,
                        RedirectStandardError = true,
                    };
                    using (Process p = Process.Start(psi))
                    {
                        // Read the pipes asynchronously so a chatty child never blocks on them.
                        var err = new System.Text.StringBuilder();
                        p.ErrorDataReceived += (s, e) => { if (e.Data != null) lock (err) err.AppendLine(e.Data); };
                        p.OutputDataReceived += (s, e) => { };
                        p.BeginErrorReadLine();
                        p.BeginOutputReadLine();
                        while (!p.WaitForExit(2))
                            while (receiver.TryRead(frame)) run.Keep(frame);
                        p.WaitForExit();
                        if (p.ExitCode != 0)
                            Assert.Fail("facecast exited with " + p.ExitCode + ": " + args + "\n" + err);
                    }
                    // Everything is sent; drain until the socket has been quiet for 300 ms.
                    long seen = -1;
                    var quiet = Stopwatch.StartNew();
                    while (quiet.ElapsedMilliseconds < 300)
                    {
                        while (receiver.TryRead(frame)) run.Keep(frame);
                        long now = receiver.Stats.Datagrams;
                        if (now != seen) { seen = now; quiet.Restart(); }
                        Thread.Sleep(5);
                    }
                    while (receiver.TryRead(frame)) run.Keep(frame);
                    if (r == runs - 1) run.Recording = Recording.Load(record);
                }
                receiver.Stop();
                run.Stats = receiver.Stats;
            }
            run.Seconds = clock.Elapsed.TotalSeconds;
            File.Delete(record);
            return run;
        }

        void Keep(FaceFrame f)
        {
            var copy = new FaceFrame();
            copy.CopyFrom(f);
            Frames.Add(copy);
        }

        /// <summary>Every frame of the recording arrived, once, in order, with nothing refused.</summary>
        public void AssertComplete(string label)
        {
            Console.WriteLine("    {0}: {1}/{2} frames, {3} datagrams, {4} rejected, {5} incomplete, {6} streams, {7:F1} s",
                label, Frames.Count, Recording.Frames.Count, Stats.Datagrams, Stats.RejectedTotal, Stats.Incomplete,
                Stats.Streams, Seconds);
            Assert.AreEqual(Recording.Frames.Count, Frames.Count, "frames received");
            Assert.AreEqual(0, Stats.RejectedTotal, "rejected: " + Stats.LastReject);
            Assert.AreEqual(0, Stats.Incomplete, "incomplete");
            Assert.AreEqual(0, Stats.RingOverflow, "ring overflow");
            for (int i = 0; i < Frames.Count; i++)
            {
                Assert.AreEqual(Recording.Frames[i].Index, Frames[i].Index, "frame order");
                Assert.AreEqual((float)Recording.Frames[i].Time, Frames[i].Time, "header time of frame " + i);
                Assert.AreEqual(Frames[0].Stream, Frames[i].Stream, "one stream");
            }
        }

        /// <summary>Counts float32 values that differ (by bit pattern) from the recording.</summary>
        public static int BitMismatches(float[] want, float[] got, int count)
        {
            int bad = 0;
            for (int k = 0; k < count; k++)
                if (FloatBits.ToInt(want[k]) != FloatBits.ToInt(got[k])) bad++;
            return bad;
        }
    }
}
