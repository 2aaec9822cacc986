using System;
using System.Threading;

namespace Facecast.Receiver
{
    /// <summary>
    /// Counters written by the network thread and read by any thread. Interlocked keeps each
    /// counter exact without a lock; a reader may see counters from slightly different moments.
    /// </summary>
    public sealed class ReceiverStats
    {
        long datagrams, bytes, frames, incomplete, streams, unmappedNames, ignoredMessages, ringOverflow;
        readonly long[] rejected = new long[Enum.GetValues(typeof(RejectReason)).Length];
        string lastReject;

        public long Datagrams { get { return Interlocked.Read(ref datagrams); } }
        public long Bytes { get { return Interlocked.Read(ref bytes); } }
        /// <summary>Frames completed (every part arrived).</summary>
        public long Frames { get { return Interlocked.Read(ref frames); } }
        /// <summary>Frames dropped with parts missing (evicted, replaced, or their stream superseded).</summary>
        public long Incomplete { get { return Interlocked.Read(ref incomplete); } }
        /// <summary>Streams started (each new stream id, PROTOCOL §1.2).</summary>
        public long Streams { get { return Interlocked.Read(ref streams); } }
        /// <summary>Blendshape names that are not ARKit-52 (e.g. VRM0 presets), ignored.</summary>
        public long UnmappedNames { get { return Interlocked.Read(ref unmappedNames); } }
        /// <summary>Valid messages this receiver has no use for (other VMC bones, FLAME expression, vertices…).</summary>
        public long IgnoredMessages { get { return Interlocked.Read(ref ignoredMessages); } }
        /// <summary>Completed frames dropped because the main thread did not take them in time.</summary>
        public long RingOverflow { get { return Interlocked.Read(ref ringOverflow); } }

        public long Rejected(RejectReason r) { return Interlocked.Read(ref rejected[(int)r]); }

        public long RejectedTotal
        {
            get
            {
                long n = 0;
                for (int i = 1; i < rejected.Length; i++) n += Interlocked.Read(ref rejected[i]);
                return n;
            }
        }

        /// <summary>Reason and detail of the most recent rejection, for a log or the inspector.</summary>
        public string LastReject { get { return Volatile.Read(ref lastReject); } }

        internal void CountDatagram(int length) { Interlocked.Increment(ref datagrams); Interlocked.Add(ref bytes, length); }
        internal void CountFrame() { Interlocked.Increment(ref frames); }
        internal void CountIncomplete() { Interlocked.Increment(ref incomplete); }
        internal void CountStream() { Interlocked.Increment(ref streams); }
        internal void CountUnmapped() { Interlocked.Increment(ref unmappedNames); }
        internal void CountIgnored() { Interlocked.Increment(ref ignoredMessages); }
        internal void CountRingOverflow() { Interlocked.Increment(ref ringOverflow); }

        internal void CountReject(RejectReason r, string detail)
        {
            Interlocked.Increment(ref rejected[(int)r]);
            Volatile.Write(ref lastReject, detail == null ? r.ToString() : r + ": " + detail);
        }

        public override string ToString()
        {
            return "datagrams " + Datagrams + ", frames " + Frames + ", incomplete " + Incomplete +
                ", rejected " + RejectedTotal + " (superseded " + Rejected(RejectReason.Superseded) + ")" +
                ", streams " + Streams + ", ring overflow " + RingOverflow;
        }
    }
}
