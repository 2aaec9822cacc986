namespace Facecast.Receiver
{
    /// <summary>What a <see cref="UdpFrameReceiver"/> listens to.</summary>
    public sealed class ReceiverOptions
    {
        /// <summary>UDP port; 0 picks a free one (see <see cref="UdpFrameReceiver.Port"/>).</summary>
        public int Port = 9000;

        /// <summary>"0.0.0.0" listens on every IPv4 interface (a sender on the LAN); "127.0.0.1" on this machine only.</summary>
        public string BindAddress = "0.0.0.0";

        public FacecastProfile Profile = FacecastProfile.Arkit;

        /// <summary>facecast's <c>--character</c>: the namespace is <c>/facecast/&lt;character&gt;</c> (not used by vmc).</summary>
        public string Character = "default";

        /// <summary>Completed frames waiting for the main thread (power of two). 64 ≈ 2 s at 30 fps.</summary>
        public int RingCapacity = 64;

        /// <summary>Kernel receive buffer in bytes, to ride out bursts (the OS may cap it).</summary>
        public int SocketBufferBytes = 1 << 20;

        public string Namespace { get { return "/facecast/" + Character; } }
    }
}
