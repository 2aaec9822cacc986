using System;

namespace Facecast.Receiver
{
    /// <summary>
    /// Turns the messages after a header into frame content for one profile. Messages are
    /// checked fully (tags, counts, finiteness) and written into a scratch frame, so a bad
    /// message leaves the frame being assembled untouched.
    /// </summary>
    public sealed class FrameContentDecoder
    {
        public const string VmcHeaderAddress = "/VMC/Thru/facecast/frame";

        readonly FacecastProfile profile;
        readonly string ns;        // "/facecast/default", no trailing slash
        readonly string arkitShapePrefix;
        readonly ReceiverStats stats;
        // Whole addresses, so decoding compares strings instead of cutting them (no garbage).
        readonly string arkitAddress, globalAddress, neckAddress, jawAddress, eyesAddress, expressionAddress, verticesAddress;
        readonly System.Collections.Generic.Dictionary<string, int> shapeByAddress =
            new System.Collections.Generic.Dictionary<string, int>(StringComparer.OrdinalIgnoreCase);

        public FrameContentDecoder(FacecastProfile profile, string ns, ReceiverStats stats)
        {
            this.profile = profile;
            this.ns = ns.TrimEnd('/');
            this.stats = stats;
            arkitShapePrefix = this.ns + "/arkit/";
            arkitAddress = this.ns + "/arkit";
            globalAddress = this.ns + "/global";
            neckAddress = this.ns + "/neck";
            jawAddress = this.ns + "/jaw";
            eyesAddress = this.ns + "/eyes";
            expressionAddress = this.ns + "/expression";
            verticesAddress = this.ns + "/vertices";
            // The namespace itself is matched case-sensitively before this lookup; the
            // shape name, as PROTOCOL §3 asks, ignoring case.
            for (int i = 0; i < ArkitNames.Count; i++) shapeByAddress.Add(arkitShapePrefix + ArkitNames.Name(i), i);
        }

        public string HeaderAddress
        {
            get { return profile == FacecastProfile.Vmc ? VmcHeaderAddress : ns + "/frame"; }
        }

        /// <summary>Decodes one message into <paramref name="frame"/>; RejectReason.None on success.</summary>
        public RejectReason Decode(OscMessage m, FaceFrame frame, out string detail)
        {
            detail = null;
            return profile == FacecastProfile.Vmc ? DecodeVmc(m, frame, ref detail) : DecodeFacecast(m, frame, ref detail);
        }

        RejectReason DecodeFacecast(OscMessage m, FaceFrame f, ref string detail)
        {
            string a = m.Address;
            if (!a.StartsWith(ns, StringComparison.Ordinal) || a.Length <= ns.Length + 1 || a[ns.Length] != '/')
            {
                detail = "address " + a + " is outside " + ns;
                return RejectReason.UnknownAddress;
            }
            if (a.StartsWith(arkitShapePrefix, StringComparison.Ordinal))
            {
                if (m.TypeTags != "f") return Bad(m, "f", ref detail);
                if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                int i;
                if (!shapeByAddress.TryGetValue(a, out i))
                {
                    stats.CountUnmapped();
                    return RejectReason.None;
                }
                return SetWeight(f, i, m.Float(0), ref detail);
            }
            if (a == arkitAddress)
            {
                if (!AllFloats(m, ArkitNames.Count)) return Bad(m, "f x 52", ref detail);
                if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                if (f.WeightMask != 0) return Duplicate(a, ref detail);
                for (int i = 0; i < ArkitNames.Count; i++) f.Weights[i] = m.Float(i);
                f.WeightMask = FaceFrame.AllWeights;
                return RejectReason.None;
            }
            if (a == globalAddress) return Rotation(m, f, FrameFields.Global, ref f.Global, ref detail);
            if (a == neckAddress) return Rotation(m, f, FrameFields.Neck, ref f.Neck, ref detail);
            if (a == jawAddress) return Rotation(m, f, FrameFields.Jaw, ref f.Jaw, ref detail);
            if (a == eyesAddress)
            {
                if (!AllFloats(m, 6)) return Bad(m, "f x 6", ref detail);
                if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                if (f.Has(FrameFields.Eyes)) return Duplicate(a, ref detail);
                f.LeftEye = new Vec3(m.Float(0), m.Float(1), m.Float(2));
                f.RightEye = new Vec3(m.Float(3), m.Float(4), m.Float(5));
                f.Fields |= FrameFields.Eyes;
                return RejectReason.None;
            }
            if (a == expressionAddress)
            {
                if (!AllFloats(m, -1)) return Bad(m, "f x n", ref detail);
                if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                stats.CountIgnored();   // FLAME coefficients: no Unity rig uses them directly
                return RejectReason.None;
            }
            if (a == verticesAddress)
            {
                string t = m.TypeTags;
                if (t.Length < 1 || t[0] != 'i' || (t.Length - 1) % 3 != 0 || t.IndexOf('i', 1) >= 0 || t.IndexOf('s') >= 0)
                    return Bad(m, "i f x 3k", ref detail);
                stats.CountIgnored();
                return RejectReason.None;
            }
            detail = "unknown address " + a;
            return RejectReason.UnknownAddress;
        }

        RejectReason DecodeVmc(OscMessage m, FaceFrame f, ref string detail)
        {
            switch (m.Address)
            {
                case "/VMC/Ext/Blend/Val":
                {
                    if (m.TypeTags != "sf") return Bad(m, "s f", ref detail);
                    if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                    int i = ArkitNames.IndexOf(m.Str(0));
                    if (i < 0)
                    {
                        stats.CountUnmapped();
                        return RejectReason.None;
                    }
                    return SetWeight(f, i, m.Float(1), ref detail);
                }
                case "/VMC/Ext/Blend/Apply":
                    if (m.TypeTags.Length != 0) return Bad(m, "no arguments", ref detail);
                    f.Fields |= FrameFields.Apply;
                    return RejectReason.None;
                case "/VMC/Ext/Bone/Pos":
                {
                    if (m.TypeTags != "sfffffff") return Bad(m, "s f f f f f f f", ref detail);
                    if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                    var q = new Quat(m.Float(4), m.Float(5), m.Float(6), m.Float(7));
                    if (q.Norm < 1e-6f)
                    {
                        detail = "bone " + m.Str(0) + " has a zero quaternion";
                        return RejectReason.BadRotation;
                    }
                    var p = new Vec3(m.Float(1), m.Float(2), m.Float(3));
                    string bone = m.Str(0);
                    if (string.Equals(bone, "Neck", StringComparison.OrdinalIgnoreCase))
                    {
                        if (f.Has(FrameFields.NeckBone)) return Duplicate("bone Neck", ref detail);
                        f.NeckBone = q;
                        f.NeckBonePosition = p;
                        f.Fields |= FrameFields.NeckBone;
                    }
                    else if (string.Equals(bone, "Head", StringComparison.OrdinalIgnoreCase))
                    {
                        if (f.Has(FrameFields.HeadBone)) return Duplicate("bone Head", ref detail);
                        f.HeadBone = q;
                        f.HeadBonePosition = p;
                        f.Fields |= FrameFields.HeadBone;
                    }
                    else stats.CountIgnored();
                    return RejectReason.None;
                }
                case "/VMC/Ext/T":
                    if (m.TypeTags != "f") return Bad(m, "f", ref detail);
                    if (!Finite(m, ref detail)) return RejectReason.NonFinite;
                    f.VmcTime = m.Float(0);
                    f.Fields |= FrameFields.StreamTime;
                    return RejectReason.None;
                default:
                    if (m.Address.StartsWith("/VMC/", StringComparison.Ordinal))
                    {
                        stats.CountIgnored();   // OK, Root/Pos, other VMC traffic: valid, not ours to use
                        return RejectReason.None;
                    }
                    detail = "unknown address " + m.Address;
                    return RejectReason.UnknownAddress;
            }
        }

        static RejectReason SetWeight(FaceFrame f, int i, float w, ref string detail)
        {
            if (f.HasWeight(i)) return Duplicate(ArkitNames.Name(i), ref detail);
            f.SetWeight(i, w);
            return RejectReason.None;
        }

        static RejectReason Rotation(OscMessage m, FaceFrame f, FrameFields field, ref Vec3 target, ref string detail)
        {
            if (!AllFloats(m, 3)) return Bad(m, "f f f", ref detail);
            if (!Finite(m, ref detail)) return RejectReason.NonFinite;
            if (f.Has(field)) return Duplicate(m.Address, ref detail);
            target = new Vec3(m.Float(0), m.Float(1), m.Float(2));
            f.Fields |= field;
            return RejectReason.None;
        }

        static bool AllFloats(OscMessage m, int n)
        {
            string t = m.TypeTags;
            if (n >= 0 ? t.Length != n : t.Length == 0) return false;
            for (int i = 0; i < t.Length; i++)
                if (t[i] != 'f') return false;
            return true;
        }

        static bool Finite(OscMessage m, ref string detail)
        {
            for (int i = 0; i < m.ArgCount; i++)
            {
                if (m.Args[i].Type != 'f') continue;
                float v = m.Args[i].Float;
                if (float.IsNaN(v) || float.IsInfinity(v))
                {
                    detail = m.Address + ": argument " + i + " is " + v;
                    return false;
                }
            }
            return true;
        }

        static RejectReason Bad(OscMessage m, string want, ref string detail)
        {
            detail = m.Address + " has tags ," + m.TypeTags + " (want " + want + ")";
            return RejectReason.BadArguments;
        }

        static RejectReason Duplicate(string what, ref string detail)
        {
            detail = what + " twice in one frame";
            return RejectReason.DuplicateShape;
        }
    }
}
