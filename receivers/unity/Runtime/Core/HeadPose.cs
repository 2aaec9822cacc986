namespace Facecast.Receiver
{
    /// <summary>
    /// The head/neck rotations of a frame in Unity's frame, whatever the profile: VMC sends
    /// Neck/Head already converted; flame sends FLAME axis-angles, converted per PROTOCOL §6
    /// (global → Neck bone, neck → Head bone, as facecast's vmc profile does).
    /// </summary>
    public static class HeadPose
    {
        /// <summary>Rotation for the neck bone (FLAME global / VMC Neck); false if the frame has none.</summary>
        public static bool TryGetNeck(FaceFrame f, out Quat q)
        {
            if (f.Has(FrameFields.NeckBone)) { q = f.NeckBone; return true; }
            if (f.Has(FrameFields.Global)) { q = FlameToUnity.Rotation(f.Global); return true; }
            q = Quat.Identity;
            return false;
        }

        /// <summary>Rotation for the head bone (FLAME neck / VMC Head); false if the frame has none.</summary>
        public static bool TryGetHead(FaceFrame f, out Quat q)
        {
            if (f.Has(FrameFields.HeadBone)) { q = f.HeadBone; return true; }
            if (f.Has(FrameFields.Neck)) { q = FlameToUnity.Rotation(f.Neck); return true; }
            q = Quat.Identity;
            return false;
        }
    }
}
