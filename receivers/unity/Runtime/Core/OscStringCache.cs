using System.Text;

namespace Facecast.Receiver
{
    /// <summary>
    /// Reuses the string for bytes seen before. Addresses and blendshape names repeat every
    /// frame, so the receive loop then allocates nothing per message, which keeps Unity's GC
    /// quiet. Direct-mapped by hash; a collision just replaces the entry. Single-threaded.
    /// </summary>
    public sealed class OscStringCache
    {
        const int Slots = 512;      // power of two; one VMC frame has ~60 distinct strings
        const int MaxLength = 64;   // longer strings are rare: decode them each time

        readonly byte[][] keys = new byte[Slots][];
        readonly string[] values = new string[Slots];

        public string Get(byte[] d, int pos, int len)
        {
            if (len > MaxLength) return Encoding.UTF8.GetString(d, pos, len);
            uint h = 2166136261;   // FNV-1a
            for (int i = 0; i < len; i++) h = (h ^ d[pos + i]) * 16777619;
            int slot = (int)(h & (Slots - 1));
            byte[] k = keys[slot];
            if (k != null && k.Length == len && Same(k, d, pos)) return values[slot];
            var key = new byte[len];
            System.Array.Copy(d, pos, key, 0, len);
            string s = Encoding.UTF8.GetString(d, pos, len);
            keys[slot] = key;
            values[slot] = s;
            return s;
        }

        static bool Same(byte[] k, byte[] d, int pos)
        {
            for (int i = 0; i < k.Length; i++)
                if (k[i] != d[pos + i]) return false;
            return true;
        }
    }
}
