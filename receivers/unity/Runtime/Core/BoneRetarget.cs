namespace Facecast.Receiver
{
    /// <summary>
    /// Puts a rotation that facecast expresses in the avatar's frame (Unity axes, for a rest pose
    /// with identity local rotations, as VRM's normalised bones) onto a real bone, whose rest
    /// local rotation and axes may be anything.
    /// <para>
    /// With B the bone's rest rotation relative to the avatar root and L its rest local
    /// rotation: local = L · B⁻¹ · q · B. The bone then turns by q about its own pivot, in the
    /// avatar's axes, and a child (Head under Neck) composes as facecast's chain does
    /// (global, then neck). For VRM-normalised bones B = L = identity and local = q.
    /// </para>
    /// </summary>
    public struct BoneRetarget
    {
        public Quat RestLocal;
        public Quat RestInAvatar;

        public BoneRetarget(Quat restLocal, Quat restInAvatar)
        {
            RestLocal = restLocal;
            RestInAvatar = restInAvatar;
        }

        public static readonly BoneRetarget Identity = new BoneRetarget(Quat.Identity, Quat.Identity);

        public Quat LocalRotation(Quat avatarRotation)
        {
            return RestLocal * RestInAvatar.Inverse() * avatarRotation * RestInAvatar;
        }
    }
}
