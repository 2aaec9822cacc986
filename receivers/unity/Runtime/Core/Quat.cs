using System;

namespace Facecast.Receiver
{
    /// <summary>
    /// Unit quaternion (x, y, z, w) with Unity's conventions: <c>a * b</c> applies b first,
    /// and <see cref="Rotate"/> matches <c>Quaternion * Vector3</c>. Math is done in double
    /// and stored as float, like Unity's Quaternion.
    /// </summary>
    public struct Quat
    {
        public float X, Y, Z, W;

        public Quat(float x, float y, float z, float w) { X = x; Y = y; Z = z; W = w; }

        public static readonly Quat Identity = new Quat(0, 0, 0, 1);

        /// <summary>Rotation of |v| radians about v (axis-angle vector, as FLAME stores rotations).</summary>
        public static Quat FromAxisAngle(Vec3 v)
        {
            double x = v.X, y = v.Y, z = v.Z;
            double angle = Math.Sqrt(x * x + y * y + z * z);
            if (angle < 1e-12) return Identity;
            double s = Math.Sin(angle * 0.5) / angle;
            return new Quat((float)(x * s), (float)(y * s), (float)(z * s), (float)Math.Cos(angle * 0.5));
        }

        /// <summary>Axis-angle vector with the angle in [0, π].</summary>
        public Vec3 ToAxisAngle()
        {
            Quat q = W < 0 ? new Quat(-X, -Y, -Z, -W) : this;
            double sin = Math.Sqrt((double)q.X * q.X + (double)q.Y * q.Y + (double)q.Z * q.Z);
            if (sin < 1e-12) return new Vec3(0, 0, 0);
            double angle = 2.0 * Math.Atan2(sin, q.W);
            double k = angle / sin;
            return new Vec3((float)(q.X * k), (float)(q.Y * k), (float)(q.Z * k));
        }

        public static Quat operator *(Quat a, Quat b)
        {
            return new Quat(
                a.W * b.X + a.X * b.W + a.Y * b.Z - a.Z * b.Y,
                a.W * b.Y - a.X * b.Z + a.Y * b.W + a.Z * b.X,
                a.W * b.Z + a.X * b.Y - a.Y * b.X + a.Z * b.W,
                a.W * b.W - a.X * b.X - a.Y * b.Y - a.Z * b.Z);
        }

        /// <summary>Inverse of a unit quaternion (its conjugate).</summary>
        public Quat Inverse() { return new Quat(-X, -Y, -Z, W); }

        public float Norm { get { return (float)Math.Sqrt((double)X * X + (double)Y * Y + (double)Z * Z + (double)W * W); } }

        public Quat Normalized()
        {
            float n = Norm;
            return n < 1e-12f ? Identity : new Quat(X / n, Y / n, Z / n, W / n);
        }

        /// <summary>v rotated by this quaternion (q v q*).</summary>
        public Vec3 Rotate(Vec3 v)
        {
            var u = new Vec3(X, Y, Z);
            Vec3 t = Vec3.Cross(u, v) * 2f;
            return v + t * W + Vec3.Cross(u, t);
        }

        public static float Dot(Quat a, Quat b) { return a.X * b.X + a.Y * b.Y + a.Z * b.Z + a.W * b.W; }

        /// <summary>Spherical interpolation along the shorter arc.</summary>
        public static Quat Slerp(Quat a, Quat b, float t)
        {
            double d = Dot(a, b);
            if (d < 0) { b = new Quat(-b.X, -b.Y, -b.Z, -b.W); d = -d; }
            double wa, wb;
            if (d > 0.9995)
            {
                // Nearly parallel: the linear blend is exact to float precision.
                wa = 1 - t;
                wb = t;
            }
            else
            {
                double theta = Math.Acos(d), sin = Math.Sin(theta);
                wa = Math.Sin((1 - t) * theta) / sin;
                wb = Math.Sin(t * theta) / sin;
            }
            return new Quat((float)(wa * a.X + wb * b.X), (float)(wa * a.Y + wb * b.Y),
                (float)(wa * a.Z + wb * b.Z), (float)(wa * a.W + wb * b.W)).Normalized();
        }

        /// <summary>Angle in radians between two rotations.</summary>
        public static float Angle(Quat a, Quat b)
        {
            // atan2 of the relative rotation's sin and cos halves: acos(dot) loses half the
            // digits near 0, where float32 inputs make it read 1e-4 rad for equal rotations.
            double ax = a.X, ay = a.Y, az = a.Z, aw = a.W, bx = b.X, by = b.Y, bz = b.Z, bw = b.W;
            double w = aw * bw + ax * bx + ay * by + az * bz;            // (a⁻¹ b).w
            double x = aw * bx - ax * bw - ay * bz + az * by;            // (a⁻¹ b).xyz
            double y = aw * by + ax * bz - ay * bw - az * bx;
            double z = aw * bz - ax * by + ay * bx - az * bw;
            return (float)(2.0 * Math.Atan2(Math.Sqrt(x * x + y * y + z * z), Math.Abs(w)));
        }

        public override string ToString() { return "(" + X + ", " + Y + ", " + Z + ", " + W + ")"; }
    }
}
