using System;
using System.Collections.Generic;
using System.IO;
using System.Text;

namespace Facecast.Receiver.Tests
{
    /// <summary>Minimal OSC encoder for building test datagrams (int → i, float → f, string → s).</summary>
    public static class OscBuilder
    {
        public const string Ns = "/facecast/default";

        public static byte[] Message(string address, params object[] args)
        {
            var tags = new StringBuilder(",");
            var payload = new MemoryStream();
            foreach (object a in args)
            {
                if (a is int) { tags.Append('i'); WriteI32(payload, (int)a); }
                else if (a is float) { tags.Append('f'); WriteI32(payload, FloatBits.ToInt((float)a)); }
                else if (a is string) { tags.Append('s'); WriteString(payload, (string)a); }
                else throw new ArgumentException("unsupported argument " + a);
            }
            var m = new MemoryStream();
            WriteString(m, address);
            WriteString(m, tags.ToString());
            payload.WriteTo(m);
            return m.ToArray();
        }

        /// <summary>A message with raw type tags and payload bytes, for malformed cases.</summary>
        public static byte[] RawMessage(string address, string tags, byte[] payload)
        {
            var m = new MemoryStream();
            WriteString(m, address);
            WriteString(m, tags);
            m.Write(payload, 0, payload.Length);
            return m.ToArray();
        }

        public static byte[] Bundle(ulong timeTag, params byte[][] elements)
        {
            var m = new MemoryStream();
            WriteString(m, "#bundle");
            WriteI32(m, (int)(timeTag >> 32));
            WriteI32(m, (int)timeTag);
            foreach (byte[] e in elements)
            {
                WriteI32(m, e.Length);
                m.Write(e, 0, e.Length);
            }
            return m.ToArray();
        }

        public static byte[] Header(string address, int frame, float time, int part, int parts, int count, int? stream)
        {
            return stream.HasValue
                ? Message(address, frame, time, part, parts, count, stream.Value)
                : Message(address, frame, time, part, parts, count);
        }

        /// <summary>A bundled arkit frame in one datagram: header + the 52-float array.</summary>
        public static byte[] ArkitFrame(int frame, int stream, float value)
        {
            return Bundle(1, Header(Ns + "/frame", frame, frame / 30f, 0, 1, 1, stream), ArkitArray(value));
        }

        public static byte[] ArkitArray(float value)
        {
            var args = new object[52];
            for (int i = 0; i < 52; i++) args[i] = value + i * 0.001f;
            return Message(Ns + "/arkit", args);
        }

        public static byte[] Concat(params byte[][] parts)
        {
            var m = new MemoryStream();
            foreach (byte[] p in parts) m.Write(p, 0, p.Length);
            return m.ToArray();
        }

        public static byte[] I32(int v)
        {
            var m = new MemoryStream();
            WriteI32(m, v);
            return m.ToArray();
        }

        static void WriteI32(Stream s, int v)
        {
            s.WriteByte((byte)(v >> 24));
            s.WriteByte((byte)(v >> 16));
            s.WriteByte((byte)(v >> 8));
            s.WriteByte((byte)v);
        }

        static void WriteString(Stream s, string v)
        {
            byte[] b = Encoding.UTF8.GetBytes(v);
            s.Write(b, 0, b.Length);
            int pad = 4 - (b.Length % 4);
            for (int i = 0; i < pad; i++) s.WriteByte(0);
        }
    }
}
