namespace Facecast.Receiver
{
    /// <summary>Blends two frames of one stream for playout between their times.</summary>
    public static class FrameInterpolation
    {
        /// <summary>
        /// output = a + (b − a)·t for weights present in both; rotations by slerp; everything
        /// else (header, fields only one frame has) from a. Allocation-free.
        /// </summary>
        public static void Lerp(FaceFrame a, FaceFrame b, float t, FaceFrame output)
        {
            output.CopyFrom(a);
            if (t <= 0f) return;
            if (t > 1f) t = 1f;
            ulong both = a.WeightMask & b.WeightMask;
            for (int i = 0; i < ArkitNames.Count; i++)
                if ((both & (1UL << i)) != 0)
                    output.Weights[i] = a.Weights[i] + (b.Weights[i] - a.Weights[i]) * t;
            FrameFields common = a.Fields & b.Fields;
            if ((common & FrameFields.Global) != 0) output.Global = AxisAngle(a.Global, b.Global, t);
            if ((common & FrameFields.Neck) != 0) output.Neck = AxisAngle(a.Neck, b.Neck, t);
            if ((common & FrameFields.Jaw) != 0) output.Jaw = AxisAngle(a.Jaw, b.Jaw, t);
            if ((common & FrameFields.Eyes) != 0)
            {
                output.LeftEye = AxisAngle(a.LeftEye, b.LeftEye, t);
                output.RightEye = AxisAngle(a.RightEye, b.RightEye, t);
            }
            if ((common & FrameFields.NeckBone) != 0) output.NeckBone = Quat.Slerp(a.NeckBone, b.NeckBone, t);
            if ((common & FrameFields.HeadBone) != 0) output.HeadBone = Quat.Slerp(a.HeadBone, b.HeadBone, t);
        }

        static Vec3 AxisAngle(Vec3 a, Vec3 b, float t)
        {
            return Quat.Slerp(Quat.FromAxisAngle(a), Quat.FromAxisAngle(b), t).ToAxisAngle();
        }
    }
}
