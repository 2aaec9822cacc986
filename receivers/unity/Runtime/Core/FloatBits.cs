using System.Runtime.InteropServices;

namespace Facecast.Receiver
{
    /// <summary>Reinterprets int32 bits as float32 without unsafe code or allocation.</summary>
    [StructLayout(LayoutKind.Explicit)]
    public struct FloatBits
    {
        [FieldOffset(0)] public int Int;
        [FieldOffset(0)] public float Float;

        public static float ToFloat(int bits) { var u = new FloatBits { Int = bits }; return u.Float; }
        public static int ToInt(float f) { var u = new FloatBits { Float = f }; return u.Int; }
    }
}
