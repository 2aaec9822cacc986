using System;
using System.Threading;

namespace Facecast.Receiver
{
    /// <summary>
    /// Lock-free single-producer / single-consumer ring of preallocated items: the network
    /// thread fills a slot and publishes it, the main thread reads it and releases it. No
    /// allocation and no lock on either side.
    /// <para>
    /// Why it is safe: only the producer writes <c>head</c> and only the consumer writes
    /// <c>tail</c>. A slot is filled before <c>Volatile.Write(head)</c> publishes it (release)
    /// and read after <c>Volatile.Read(head)</c> sees it (acquire), so the consumer never sees
    /// a half-written item; the producer reuses a slot only after <c>tail</c> has passed it.
    /// </para>
    /// When full, the producer's newest item is refused (the caller counts it): the consumer
    /// owns the older slots, so dropping the oldest would need a lock or a CAS loop.
    /// </summary>
    public sealed class SpscRing<T> where T : class
    {
        readonly T[] slots;
        readonly int mask;
        long head;   // next slot to write; written by the producer only
        long tail;   // next slot to read; written by the consumer only

        public SpscRing(int capacity, Func<T> create)
        {
            if (capacity < 2 || (capacity & (capacity - 1)) != 0)
                throw new ArgumentException("capacity must be a power of two, at least 2", "capacity");
            slots = new T[capacity];
            for (int i = 0; i < capacity; i++) slots[i] = create();
            mask = capacity - 1;
        }

        public int Capacity { get { return slots.Length; } }

        /// <summary>Items published and not yet released (a snapshot; either thread).</summary>
        public int Count { get { return (int)(Volatile.Read(ref head) - Volatile.Read(ref tail)); } }

        /// <summary>Producer: the slot to fill next, or null if the ring is full.</summary>
        public T TryBeginWrite()
        {
            long h = head;
            if (h - Volatile.Read(ref tail) >= slots.Length) return null;
            return slots[h & mask];
        }

        /// <summary>Producer: publishes the slot returned by <see cref="TryBeginWrite"/>.</summary>
        public void EndWrite()
        {
            Volatile.Write(ref head, head + 1);
        }

        /// <summary>Consumer: the oldest published item, or null if none. Valid until <see cref="EndRead"/>.</summary>
        public T TryBeginRead()
        {
            long t = tail;
            if (t == Volatile.Read(ref head)) return null;
            return slots[t & mask];
        }

        /// <summary>Consumer: hands the slot from <see cref="TryBeginRead"/> back to the producer.</summary>
        public void EndRead()
        {
            Volatile.Write(ref tail, tail + 1);
        }
    }
}
