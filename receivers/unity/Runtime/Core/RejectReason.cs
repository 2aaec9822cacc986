namespace Facecast.Receiver
{
    /// <summary>Why a datagram (or, unbundled, one message) was not used. Counted in <see cref="ReceiverStats"/>.</summary>
    public enum RejectReason
    {
        None = 0,
        NotOsc,          // the OSC parser refused it (see OscError in the detail)
        MissingHeader,   // no facecast frame header where one is required
        BadHeader,       // header with wrong tags, argument count or values
        OtherNamespace,  // a facecast header of another character or profile
        CountMismatch,   // header's message count differs from the bundle's: truncated
        BadArguments,    // a known address with the wrong type tags or argument count
        NonFinite,       // NaN or infinity
        BadRotation,     // a zero-length quaternion
        UnknownAddress,
        DuplicateShape,  // a shape or group set twice in one frame
        DuplicatePart,   // a part already received, or a part of a frame already complete
        Superseded,      // from a stream a newer one replaced (PROTOCOL §1.2)
        InternalError,   // an exception in the receiver itself (a bug), caught so the loop survives
    }
}
