namespace Facecast.Receiver
{
    /// <summary>
    /// PROTOCOL §6. FLAME is right-handed (Y up, face along +Z, +X = subject's left); Unity is
    /// left-handed (Y up, face along +Z, −X = subject's left). The change is the mirror
    /// M = diag(−1, 1, 1), so R_unity = M R_flame M: rotations, being pseudovectors, keep x and
    /// negate y and z.
    /// </summary>
    public static class FlameToUnity
    {
        public static Vec3 Position(Vec3 p) { return new Vec3(-p.X, p.Y, p.Z); }

        public static Vec3 AxisAngle(Vec3 v) { return new Vec3(v.X, -v.Y, -v.Z); }

        public static Quat Quaternion(Quat q) { return new Quat(q.X, -q.Y, -q.Z, q.W); }

        /// <summary>A FLAME axis-angle rotation (global, neck, jaw, eye) as a Unity rotation.</summary>
        public static Quat Rotation(Vec3 flameAxisAngle)
        {
            return Quat.FromAxisAngle(AxisAngle(flameAxisAngle));
        }
    }
}
