using UnityEngine;

namespace Facecast.Receiver.Unity
{
    /// <summary>Core math types ↔ UnityEngine's. Same component order and conventions.</summary>
    static class UnityMath
    {
        public static Quat ToCore(Quaternion q) { return new Quat(q.x, q.y, q.z, q.w); }
        public static Quaternion ToUnity(Quat q) { return new Quaternion(q.X, q.Y, q.Z, q.W); }
    }
}
