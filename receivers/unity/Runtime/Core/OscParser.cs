using System;
using System.Text;

namespace Facecast.Receiver
{
    /// <summary>
    /// OSC 1.0 decoder for the subset facecast sends: messages and (nested) bundles with
    /// <c>i f s</c> arguments, big-endian, 4-byte padded. Malformed input is reported through
    /// the return value, never by throwing, so one bad datagram cannot stop a receive loop.
    /// </summary>
    public static class OscParser
    {
        /// <summary>PROTOCOL §1: facecast never nests deeper; deeper input is refused.</summary>
        public const int MaxBundleDepth = 4;

        /// <summary>Bounds the work one datagram can cause (a 64 KiB datagram holds at most ~8k messages).</summary>
        public const int MaxMessages = 4096;

        static readonly byte[] BundleTag = Encoding.ASCII.GetBytes("#bundle\0");

        /// <summary>Parses <paramref name="length"/> bytes at <paramref name="offset"/> into <paramref name="packet"/>.</summary>
        public static OscError Parse(byte[] data, int offset, int length, OscPacket packet, out string detail)
        {
            packet.Clear();
            detail = null;
            if (length <= 0)
            {
                detail = "empty datagram";
                return OscError.Empty;
            }
            if ((length & 3) != 0)
            {
                detail = "length " + length + " is not a multiple of 4";
                return OscError.LengthNotMultipleOf4;
            }
            if (IsBundle(data, offset, length))
            {
                packet.IsBundle = true;
                return ParseBundle(data, offset, offset + length, 1, packet, out detail);
            }
            return ParseMessage(data, offset, offset + length, packet, out detail);
        }

        static bool IsBundle(byte[] d, int pos, int len)
        {
            if (len < 8) return false;
            for (int i = 0; i < 8; i++)
                if (d[pos + i] != BundleTag[i]) return false;
            return true;
        }

        static OscError ParseBundle(byte[] d, int pos, int end, int depth, OscPacket packet, out string detail)
        {
            detail = null;
            if (depth > MaxBundleDepth)
            {
                detail = "bundles nested more than " + MaxBundleDepth + " deep";
                return OscError.BundleTooDeep;
            }
            if (end - pos < 16)
            {
                detail = "bundle shorter than its time tag at byte " + pos;
                return OscError.TruncatedBundle;
            }
            ulong tag = ReadU64(d, pos + 8);
            if (depth == 1) packet.TimeTag = tag;
            pos += 16;
            while (pos < end)
            {
                if (end - pos < 4)
                {
                    detail = "truncated element size at byte " + pos;
                    return OscError.TruncatedBundle;
                }
                int size = ReadI32(d, pos);
                pos += 4;
                if (size <= 0 || (size & 3) != 0)
                {
                    detail = "element size " + size + " at byte " + (pos - 4) + " is not a positive multiple of 4";
                    return OscError.BadBundleElementSize;
                }
                if (size > end - pos)
                {
                    detail = "element of " + size + " bytes at byte " + pos + " runs past the end (" + (end - pos) + " left)";
                    return OscError.TruncatedBundle;
                }
                OscError e = IsBundle(d, pos, size)
                    ? ParseBundle(d, pos, pos + size, depth + 1, packet, out detail)
                    : ParseMessage(d, pos, pos + size, packet, out detail);
                if (e != OscError.None) return e;
                pos += size;
            }
            return OscError.None;
        }

        static OscError ParseMessage(byte[] d, int pos, int end, OscPacket packet, out string detail)
        {
            detail = null;
            if (packet.Count >= MaxMessages)
            {
                detail = "more than " + MaxMessages + " messages";
                return OscError.TooManyMessages;
            }
            if (d[pos] != (byte)'/')
            {
                detail = "message at byte " + pos + " does not start with '/'";
                return OscError.BadAddress;
            }
            string address;
            OscError e = ReadString(d, ref pos, end, packet.Strings, 0, out address, out detail);
            if (e != OscError.None) return e;

            if (pos >= end || d[pos] != (byte)',')
            {
                detail = "message " + address + " has no type tag string";
                return OscError.MissingTypeTags;
            }
            string tags;
            e = ReadString(d, ref pos, end, packet.Strings, 1, out tags, out detail);   // without the ','
            if (e != OscError.None) return e;

            var msg = packet.NextMessage();
            msg.Address = address;
            msg.TypeTags = tags;
            for (int i = 0; i < tags.Length; i++)
            {
                var arg = new OscArg { Type = tags[i] };
                switch (tags[i])
                {
                    case 'i':
                    case 'f':
                        if (end - pos < 4)
                        {
                            detail = address + ": argument " + i + " ('" + tags[i] + "') truncated";
                            return OscError.TruncatedArgument;
                        }
                        int bits = ReadI32(d, pos);
                        pos += 4;
                        if (tags[i] == 'i') arg.Int = bits;
                        else arg.Float = FloatBits.ToFloat(bits);
                        break;
                    case 's':
                        e = ReadString(d, ref pos, end, packet.Strings, 0, out arg.String, out detail);
                        if (e != OscError.None)
                        {
                            if (e == OscError.UnterminatedString) e = OscError.TruncatedArgument;
                            detail = address + ": argument " + i + " ('s'): " + detail;
                            return e;
                        }
                        break;
                    default:
                        detail = address + ": unsupported type tag '" + tags[i] + "' (facecast sends only i f s)";
                        return OscError.UnsupportedTypeTag;
                }
                msg.AddArg(arg);
            }
            if (pos != end)
            {
                // Trailing bytes mean the tags and the payload disagree.
                detail = address + ": " + (end - pos) + " bytes after the last argument";
                return OscError.TruncatedArgument;
            }
            return OscError.None;
        }

        static OscError ReadString(byte[] d, ref int pos, int end, OscStringCache cache, int skip, out string s, out string detail)
        {
            s = null;
            detail = null;
            int nul = Array.IndexOf(d, (byte)0, pos, end - pos);
            if (nul < 0)
            {
                detail = "unterminated string at byte " + pos;
                return OscError.UnterminatedString;
            }
            int padded = pos + ((nul - pos) / 4 + 1) * 4;
            if (padded > end)
            {
                detail = "string padding at byte " + pos + " runs past the end";
                return OscError.UnterminatedString;
            }
            s = cache.Get(d, pos + skip, nul - pos - skip);
            pos = padded;
            return OscError.None;
        }

        static int ReadI32(byte[] d, int p)
        {
            return (d[p] << 24) | (d[p + 1] << 16) | (d[p + 2] << 8) | d[p + 3];
        }

        static ulong ReadU64(byte[] d, int p)
        {
            return ((ulong)(uint)ReadI32(d, p) << 32) | (uint)ReadI32(d, p + 4);
        }
    }
}
