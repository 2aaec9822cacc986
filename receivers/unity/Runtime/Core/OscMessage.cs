namespace Facecast.Receiver
{
    /// <summary>One OSC argument. Only the three types facecast sends exist (PROTOCOL §1).</summary>
    public struct OscArg
    {
        public char Type;     // 'i', 'f' or 's'
        public int Int;
        public float Float;
        public string String;
    }

    /// <summary>
    /// A decoded OSC message. Instances are reused by <see cref="OscPacket"/> so the
    /// network thread does not allocate an argument array per message.
    /// </summary>
    public sealed class OscMessage
    {
        public string Address;
        public string TypeTags;   // without the leading ','
        public OscArg[] Args = new OscArg[64];
        public int ArgCount;

        public float Float(int i) { return Args[i].Float; }
        public int Int(int i) { return Args[i].Int; }
        public string Str(int i) { return Args[i].String; }

        internal void Reset()
        {
            Address = null;
            TypeTags = null;
            ArgCount = 0;
        }

        internal void AddArg(OscArg arg)
        {
            if (ArgCount == Args.Length)
                System.Array.Resize(ref Args, Args.Length * 2);
            Args[ArgCount++] = arg;
        }
    }
}
