namespace Facecast.Receiver
{
    public enum AssemblyResult
    {
        /// <summary>Accepted; its frame still waits for other parts.</summary>
        Pending,
        /// <summary>Accepted and the frame is complete: it was written to the output frame.</summary>
        Complete,
        /// <summary>Refused; see <see cref="FrameAssembler.LastReject"/>.</summary>
        Rejected,
    }

    /// <summary>
    /// Reassembles facecast frames from datagrams (PROTOCOL §1, §1.2): bundled frames split
    /// over several parts, unbundled frames (a bare header, then one bare message per
    /// datagram), and the stream rule. Single-threaded: used by the network thread only.
    /// </summary>
    public sealed class FrameAssembler
    {
        public const int MaxPendingFrames = 8;

        sealed class Pending
        {
            public bool Active;
            public readonly FaceFrame Frame = new FaceFrame();
            public readonly bool[] Got = new bool[FrameHeader.MaxParts];
            public int Parts, Received;
            public long Seq;
        }

        struct Completed
        {
            public long Stream;
            public int Index, Parts, TimeBits;
        }

        readonly FrameContentDecoder decoder;
        readonly ReceiverStats stats;
        readonly string headerAddress;
        readonly StreamTracker streams = new StreamTracker();
        readonly Pending[] pending = new Pending[MaxPendingFrames];
        readonly Pending unbundled = new Pending();
        readonly FaceFrame scratch = new FaceFrame();
        readonly Completed[] recent = new Completed[MaxPendingFrames];
        int recentNext, recentCount;
        // Bare messages after a refused unbundled header belong to nothing: refused for this reason.
        RejectReason discardBare;
        long seq;

        public FrameAssembler(FacecastProfile profile, string ns, ReceiverStats stats)
        {
            this.stats = stats;
            decoder = new FrameContentDecoder(profile, ns, stats);
            headerAddress = decoder.HeaderAddress;
            for (int i = 0; i < pending.Length; i++) pending[i] = new Pending();
        }

        public RejectReason LastReject { get; private set; }
        public string LastRejectDetail { get; private set; }

        /// <summary>Stream id of the current stream, if any frame was seen.</summary>
        public bool TryGetCurrentStream(out long key)
        {
            key = streams.Current;
            return streams.HasCurrent;
        }

        /// <summary>
        /// Feeds one parsed datagram. When it completes a frame, the frame is copied into
        /// <paramref name="output"/> with <see cref="FaceFrame.ArrivalTime"/> = <paramref name="arrival"/>.
        /// </summary>
        public AssemblyResult Accept(OscPacket p, double arrival, FaceFrame output)
        {
            if (p.Count == 0) return Reject(RejectReason.MissingHeader, "empty bundle");
            OscMessage first = p[0];
            if (first.Address == headerAddress)
            {
                FrameHeader h;
                string detail;
                RejectReason r = FrameHeader.TryParse(first, out h, out detail);
                if (r != RejectReason.None)
                {
                    if (!p.IsBundle) DropUnbundled(r);
                    return Reject(r, detail);
                }
                return p.IsBundle ? AcceptBundled(p, h, arrival, output) : AcceptBareHeader(h, arrival, output);
            }
            if (FrameHeader.LooksLikeHeader(first) && first.Address.EndsWith("/frame", System.StringComparison.Ordinal))
                return Reject(RejectReason.OtherNamespace, first.Address + " (listening for " + headerAddress + ")");
            if (!p.IsBundle) return AcceptBareMessage(first, arrival, output);
            return Reject(RejectReason.MissingHeader, "bundle does not start with " + headerAddress);
        }

        AssemblyResult AcceptBundled(OscPacket p, FrameHeader h, double arrival, FaceFrame output)
        {
            if (h.Count != p.Count - 1)
                return Reject(RejectReason.CountMismatch,
                    "header announces " + h.Count + " messages, bundle has " + (p.Count - 1) + " (truncated?)");
            if (!CheckStream(h)) return Reject(RejectReason.Superseded, "stream " + h.Stream + " was replaced");

            scratch.ClearContentOnly();
            for (int i = 1; i < p.Count; i++)
            {
                string detail;
                RejectReason r = decoder.Decode(p[i], scratch, out detail);
                if (r != RejectReason.None) return Reject(r, detail);
            }

            Pending slot = Find(h, p.TimeTag);
            if (slot == null)
            {
                if (WasCompleted(h)) return Reject(RejectReason.DuplicatePart, "frame " + h.Frame + " is already complete");
                slot = Start(h, p.TimeTag);
            }
            if (slot.Got[h.Part]) return Reject(RejectReason.DuplicatePart, "frame " + h.Frame + " part " + h.Part + " twice");
            if (!slot.Frame.TryMerge(scratch))
                return Reject(RejectReason.DuplicateShape, "frame " + h.Frame + " part " + h.Part + " repeats a shape or group");
            slot.Got[h.Part] = true;
            slot.Received++;
            slot.Frame.ArrivalTime = arrival;
            if (slot.Received < slot.Parts) return AssemblyResult.Pending;
            return Finish(slot, output);
        }

        AssemblyResult AcceptBareHeader(FrameHeader h, double arrival, FaceFrame output)
        {
            // A new header ends the previous unbundled frame, complete or not.
            DropUnbundled(RejectReason.None);
            if (h.Part != 0 || h.Count != 0)
            {
                discardBare = RejectReason.BadHeader;
                return Reject(RejectReason.BadHeader, "unbundled header must be part 0 with count 0");
            }
            if (!CheckStream(h))
            {
                discardBare = RejectReason.Superseded;
                return Reject(RejectReason.Superseded, "stream " + h.Stream + " was replaced");
            }
            Init(unbundled, h, 0);
            unbundled.Received = 1;   // parts counts the header itself
            unbundled.Frame.ArrivalTime = arrival;
            if (unbundled.Received < unbundled.Parts) return AssemblyResult.Pending;
            return Finish(unbundled, output);
        }

        AssemblyResult AcceptBareMessage(OscMessage m, double arrival, FaceFrame output)
        {
            if (!unbundled.Active)
            {
                if (discardBare != RejectReason.None)
                    return Reject(discardBare, m.Address + " follows a refused header (" + discardBare + ")");
                return Reject(RejectReason.MissingHeader, m.Address + " arrived without a frame header");
            }
            scratch.ClearContentOnly();
            string detail;
            RejectReason r = decoder.Decode(m, scratch, out detail);
            if (r != RejectReason.None) return Reject(r, detail);
            if (!unbundled.Frame.TryMerge(scratch))
                return Reject(RejectReason.DuplicateShape, m.Address + " twice in frame " + unbundled.Frame.Index);
            unbundled.Received++;
            unbundled.Frame.ArrivalTime = arrival;
            if (unbundled.Received < unbundled.Parts) return AssemblyResult.Pending;
            return Finish(unbundled, output);
        }

        /// <summary>Applies §1.2; false if the header's stream is superseded.</summary>
        bool CheckStream(FrameHeader h)
        {
            switch (streams.Observe(h.StreamKey))
            {
                case StreamVerdict.Superseded:
                    return false;
                case StreamVerdict.New:
                    // The replaced stream's waiting frames can never be shown: drop them.
                    for (int i = 0; i < pending.Length; i++)
                        if (pending[i].Active) Drop(pending[i]);
                    DropUnbundled(RejectReason.None);
                    recentCount = recentNext = 0;
                    stats.CountStream();
                    return true;
                default:
                    return true;
            }
        }

        Pending Find(FrameHeader h, ulong timeTag)
        {
            for (int i = 0; i < pending.Length; i++)
            {
                Pending s = pending[i];
                if (!s.Active || s.Frame.Index != h.Frame) continue;
                if (s.Parts == h.Parts && s.Frame.TimeTag == timeTag &&
                    FloatBits.ToInt(s.Frame.Time) == FloatBits.ToInt(h.Time))
                    return s;
                // Same index, different frame (a restart or stale parts): the newcomer replaces it.
                Drop(s);
            }
            return null;
        }

        Pending Start(FrameHeader h, ulong timeTag)
        {
            Pending free = null, oldest = null;
            for (int i = 0; i < pending.Length; i++)
            {
                Pending s = pending[i];
                if (!s.Active) { free = s; break; }
                if (oldest == null || s.Seq < oldest.Seq) oldest = s;
            }
            if (free == null)
            {
                Drop(oldest);   // at most 8 frames wait: the one that started first goes
                free = oldest;
            }
            Init(free, h, timeTag);
            return free;
        }

        void Init(Pending s, FrameHeader h, ulong timeTag)
        {
            s.Active = true;
            s.Parts = h.Parts;
            s.Received = 0;
            s.Seq = ++seq;
            System.Array.Clear(s.Got, 0, h.Parts);
            FaceFrame f = s.Frame;
            f.Clear();
            f.Index = h.Frame;
            f.Time = h.Time;
            f.Stream = h.Stream;
            f.HasStream = h.HasStream;
            f.TimeTag = timeTag;
        }

        AssemblyResult Finish(Pending s, FaceFrame output)
        {
            s.Active = false;
            output.CopyFrom(s.Frame);
            recent[recentNext] = new Completed
            {
                Stream = s.Frame.HasStream ? s.Frame.Stream : StreamTracker.NoStreamId,
                Index = s.Frame.Index,
                Parts = s.Parts,
                TimeBits = FloatBits.ToInt(s.Frame.Time),
            };
            recentNext = (recentNext + 1) % recent.Length;
            if (recentCount < recent.Length) recentCount++;
            stats.CountFrame();
            return AssemblyResult.Complete;
        }

        bool WasCompleted(FrameHeader h)
        {
            for (int i = 0; i < recentCount; i++)
            {
                Completed c = recent[i];
                if (c.Index == h.Frame && c.Stream == h.StreamKey && c.Parts == h.Parts && c.TimeBits == FloatBits.ToInt(h.Time))
                    return true;
            }
            return false;
        }

        void Drop(Pending s)
        {
            s.Active = false;
            stats.CountIncomplete();
        }

        void DropUnbundled(RejectReason refuseFollowers)
        {
            if (unbundled.Active) Drop(unbundled);
            discardBare = refuseFollowers;
        }

        AssemblyResult Reject(RejectReason r, string detail)
        {
            LastReject = r;
            LastRejectDetail = detail;
            stats.CountReject(r, detail);
            return AssemblyResult.Rejected;
        }
    }
}
