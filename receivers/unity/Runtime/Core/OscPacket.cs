using System.Collections.Generic;

namespace Facecast.Receiver
{
    /// <summary>
    /// One datagram after parsing: either a bare message or a bundle, whose (possibly nested)
    /// messages are flattened in order. Reused across datagrams to keep the receive loop
    /// free of per-message garbage.
    /// </summary>
    public sealed class OscPacket
    {
        /// <summary>The datagram was a <c>#bundle</c> (bundled packing).</summary>
        public bool IsBundle;

        /// <summary>Time tag of the outermost bundle (NTP 32.32); 1 means "immediately".</summary>
        public ulong TimeTag;

        readonly List<OscMessage> messages = new List<OscMessage>();
        internal readonly OscStringCache Strings = new OscStringCache();
        int count;

        public int Count { get { return count; } }
        public OscMessage this[int i] { get { return messages[i]; } }

        public void Clear()
        {
            IsBundle = false;
            TimeTag = 0;
            count = 0;
        }

        internal OscMessage NextMessage()
        {
            if (count == messages.Count)
                messages.Add(new OscMessage());
            var m = messages[count++];
            m.Reset();
            return m;
        }
    }
}
