namespace Facecast.Receiver
{
    /// <summary>Which facecast OSC profile a receiver listens for (PROTOCOL §2–4).</summary>
    public enum FacecastProfile
    {
        /// <summary><c>&lt;ns&gt;/arkit</c>, array or per-shape (the flame groups are accepted too).</summary>
        Arkit,
        /// <summary><c>&lt;ns&gt;/arkit</c>, <c>/neck</c>, <c>/global</c>, <c>/jaw</c>, <c>/eyes</c> in FLAME's frame.</summary>
        Flame,
        /// <summary>VMC Blend/Val + Apply and Bone/Pos Neck/Head, already in Unity's frame.</summary>
        Vmc,
    }
}
