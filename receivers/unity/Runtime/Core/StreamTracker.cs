namespace Facecast.Receiver
{
    public enum StreamVerdict { Current, New, Superseded }

    /// <summary>
    /// PROTOCOL §1.2 for one namespace: the stream seen last is current; the ones it replaced
    /// are superseded and their late datagrams (the paced tail of a stopped sender) are refused.
    /// Ids are compared for equality only.
    /// </summary>
    public sealed class StreamTracker
    {
        /// <summary>Key of a header without a stream id (five-argument headers).</summary>
        public const long NoStreamId = long.MinValue;

        public const int RememberedSuperseded = 8;

        readonly long[] superseded = new long[RememberedSuperseded];
        int supersededCount, supersededNext;
        bool hasCurrent;
        long current;

        public bool HasCurrent { get { return hasCurrent; } }
        public long Current { get { return current; } }

        public StreamVerdict Observe(long key)
        {
            if (hasCurrent && key == current) return StreamVerdict.Current;
            for (int i = 0; i < supersededCount; i++)
                if (superseded[i] == key) return StreamVerdict.Superseded;
            if (hasCurrent)
            {
                superseded[supersededNext] = current;
                supersededNext = (supersededNext + 1) % RememberedSuperseded;
                if (supersededCount < RememberedSuperseded) supersededCount++;
            }
            current = key;
            hasCurrent = true;
            return StreamVerdict.New;
        }

        public void Reset()
        {
            hasCurrent = false;
            supersededCount = supersededNext = 0;
        }
    }
}
