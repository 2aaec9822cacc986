using System.Diagnostics;

namespace Facecast.Receiver
{
    /// <summary>
    /// One clock for arrival stamps (network thread) and playout (main thread): Stopwatch is
    /// monotonic and thread-safe, unlike Unity's Time, which the network thread may not call.
    /// </summary>
    public static class MonotonicClock
    {
        static readonly double tickSeconds = 1.0 / Stopwatch.Frequency;

        public static double Now { get { return Stopwatch.GetTimestamp() * tickSeconds; } }
    }
}
