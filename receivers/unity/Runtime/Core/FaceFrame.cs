using System;

namespace Facecast.Receiver
{
    /// <summary>Which optional parts a <see cref="FaceFrame"/> carries.</summary>
    [Flags]
    public enum FrameFields
    {
        None = 0,
        Global = 1 << 0,     // FLAME global (root) axis-angle, FLAME frame
        Neck = 1 << 1,       // FLAME neck axis-angle, FLAME frame
        Jaw = 1 << 2,        // FLAME jaw axis-angle, FLAME frame
        Eyes = 1 << 3,       // FLAME eyes axis-angle ×2, FLAME frame
        NeckBone = 1 << 4,   // VMC "Neck" bone: Unity local rotation
        HeadBone = 1 << 5,   // VMC "Head" bone: Unity local rotation
        Apply = 1 << 6,      // VMC Blend/Apply seen
        StreamTime = 1 << 7, // VMC Ext/T seen
    }

    /// <summary>
    /// One animation frame as received. Preallocated and copied field by field (never
    /// reallocated) so it can live in the lock-free ring and the playout buffer.
    /// </summary>
    public sealed class FaceFrame
    {
        // Header (PROTOCOL §1).
        public int Index;
        public float Time;
        public int Stream;
        public bool HasStream;     // false for five-argument headers of older senders
        public ulong TimeTag;
        public double ArrivalTime; // receiver clock (seconds) when the last part arrived

        /// <summary>ARKit weights in canonical order, 0–1; only slots in <see cref="WeightMask"/> are set.</summary>
        public readonly float[] Weights = new float[ArkitNames.Count];
        public ulong WeightMask;

        public FrameFields Fields;
        public Vec3 Global, Neck, Jaw, LeftEye, RightEye;
        public Quat NeckBone = Quat.Identity, HeadBone = Quat.Identity;
        public Vec3 NeckBonePosition, HeadBonePosition;
        public float VmcTime;

        public const ulong AllWeights = (1UL << ArkitNames.Count) - 1;

        public bool Has(FrameFields f) { return (Fields & f) == f; }
        public bool HasWeight(int i) { return (WeightMask & (1UL << i)) != 0; }

        public void SetWeight(int i, float w)
        {
            Weights[i] = w;
            WeightMask |= 1UL << i;
        }

        public void Clear()
        {
            Index = 0;
            Time = 0;
            Stream = 0;
            HasStream = false;
            TimeTag = 0;
            ArrivalTime = 0;
            Array.Clear(Weights, 0, Weights.Length);
            WeightMask = 0;
            ClearContent();
        }

        void ClearContent()
        {
            Fields = FrameFields.None;
            Global = Neck = Jaw = LeftEye = RightEye = default(Vec3);
            NeckBone = HeadBone = Quat.Identity;
            NeckBonePosition = HeadBonePosition = default(Vec3);
            VmcTime = 0;
        }

        public void CopyFrom(FaceFrame o)
        {
            Index = o.Index;
            Time = o.Time;
            Stream = o.Stream;
            HasStream = o.HasStream;
            TimeTag = o.TimeTag;
            ArrivalTime = o.ArrivalTime;
            Array.Copy(o.Weights, Weights, Weights.Length);
            WeightMask = o.WeightMask;
            Fields = o.Fields;
            Global = o.Global;
            Neck = o.Neck;
            Jaw = o.Jaw;
            LeftEye = o.LeftEye;
            RightEye = o.RightEye;
            NeckBone = o.NeckBone;
            HeadBone = o.HeadBone;
            NeckBonePosition = o.NeckBonePosition;
            HeadBonePosition = o.HeadBonePosition;
            VmcTime = o.VmcTime;
        }

        /// <summary>
        /// Adds the content of one part (header fields untouched). Returns false, changing
        /// nothing, if the part repeats a shape or group this frame already has.
        /// </summary>
        public bool TryMerge(FaceFrame part)
        {
            const FrameFields repeatable = FrameFields.StreamTime;
            if ((WeightMask & part.WeightMask) != 0) return false;
            if ((Fields & part.Fields & ~repeatable) != 0) return false;
            for (int i = 0; i < ArkitNames.Count; i++)
                if (part.HasWeight(i)) Weights[i] = part.Weights[i];
            WeightMask |= part.WeightMask;
            if (part.Has(FrameFields.Global)) Global = part.Global;
            if (part.Has(FrameFields.Neck)) Neck = part.Neck;
            if (part.Has(FrameFields.Jaw)) Jaw = part.Jaw;
            if (part.Has(FrameFields.Eyes)) { LeftEye = part.LeftEye; RightEye = part.RightEye; }
            if (part.Has(FrameFields.NeckBone)) { NeckBone = part.NeckBone; NeckBonePosition = part.NeckBonePosition; }
            if (part.Has(FrameFields.HeadBone)) { HeadBone = part.HeadBone; HeadBonePosition = part.HeadBonePosition; }
            if (part.Has(FrameFields.StreamTime)) VmcTime = part.VmcTime;
            Fields |= part.Fields;
            return true;
        }

        /// <summary>Resets the content (weights and groups), keeping the header.</summary>
        public void ClearContentOnly()
        {
            Array.Clear(Weights, 0, Weights.Length);
            WeightMask = 0;
            ClearContent();
        }
    }
}
