namespace Facecast.Receiver.Tests
{
    /// <summary>Parser + assembler as the network thread runs them, for feeding hand-made datagrams.</summary>
    public sealed class AssemblyHarness
    {
        public readonly ReceiverStats Stats = new ReceiverStats();
        public readonly FrameAssembler Assembler;
        public readonly FaceFrame Output = new FaceFrame();
        readonly OscPacket packet = new OscPacket();

        public AssemblyHarness(FacecastProfile profile = FacecastProfile.Arkit, string ns = OscBuilder.Ns)
        {
            Assembler = new FrameAssembler(profile, ns, Stats);
        }

        public RejectReason LastReject { get { return Assembler.LastReject; } }

        public AssemblyResult Feed(byte[] d, double arrival = 0)
        {
            string detail;
            if (OscParser.Parse(d, 0, d.Length, packet, out detail) != OscError.None)
                throw new System.InvalidOperationException("test datagram is not valid OSC: " + detail);
            return Assembler.Accept(packet, arrival, Output);
        }
    }
}
