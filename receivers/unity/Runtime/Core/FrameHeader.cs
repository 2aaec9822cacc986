namespace Facecast.Receiver
{
    /// <summary>The facecast frame header <c>frame time part parts count [stream]</c> (PROTOCOL §1).</summary>
    public struct FrameHeader
    {
        public const int MaxParts = 320;

        public int Frame;
        public float Time;
        public int Part;
        public int Parts;
        public int Count;
        public bool HasStream;
        public int Stream;

        public long StreamKey { get { return HasStream ? Stream : StreamTracker.NoStreamId; } }

        /// <summary>True if the message has a header's shape: <c>i f i i i i</c>, or <c>i f i i i</c> from older senders.</summary>
        public static bool LooksLikeHeader(OscMessage m)
        {
            return m.TypeTags == "ifiiii" || m.TypeTags == "ifiii";
        }

        public static RejectReason TryParse(OscMessage m, out FrameHeader h, out string detail)
        {
            h = default(FrameHeader);
            detail = null;
            if (!LooksLikeHeader(m))
            {
                detail = "header " + m.Address + " has tags ," + m.TypeTags + " (want ,ifiiii)";
                return RejectReason.BadHeader;
            }
            h.Frame = m.Int(0);
            h.Time = m.Float(1);
            h.Part = m.Int(2);
            h.Parts = m.Int(3);
            h.Count = m.Int(4);
            h.HasStream = m.ArgCount == 6;
            if (h.HasStream) h.Stream = m.Int(5);
            if (float.IsNaN(h.Time) || float.IsInfinity(h.Time))
            {
                detail = "header time is not finite";
                return RejectReason.NonFinite;
            }
            if (h.Frame < 0 || h.Parts < 1 || h.Parts > MaxParts || h.Part < 0 || h.Part >= h.Parts || h.Count < 0)
            {
                detail = "header frame " + h.Frame + " part " + h.Part + "/" + h.Parts + " count " + h.Count + " out of range";
                return RejectReason.BadHeader;
            }
            return RejectReason.None;
        }
    }
}
