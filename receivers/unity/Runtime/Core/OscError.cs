namespace Facecast.Receiver
{
    /// <summary>Why a datagram was not valid OSC 1.0 (as facecast sends it).</summary>
    public enum OscError
    {
        None = 0,
        Empty,
        LengthNotMultipleOf4,
        BadAddress,
        UnterminatedString,
        MissingTypeTags,
        UnsupportedTypeTag,
        TruncatedArgument,
        TruncatedBundle,
        BadBundleElementSize,
        BundleTooDeep,
        TooManyMessages,
    }
}
