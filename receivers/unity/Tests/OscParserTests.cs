using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class OscParserTests
    {
        readonly OscPacket packet = new OscPacket();

        OscError Parse(byte[] d)
        {
            string detail;
            return OscParser.Parse(d, 0, d.Length, packet, out detail);
        }

        [Test]
        public void ParsesMessageWithIntFloatString()
        {
            byte[] d = OscBuilder.Message("/a/b", 7, 0.5f, "Neck", -3);
            Assert.AreEqual(OscError.None, Parse(d));
            Assert.IsFalse(packet.IsBundle);
            Assert.AreEqual(1, packet.Count);
            OscMessage m = packet[0];
            Assert.AreEqual("/a/b", m.Address);
            Assert.AreEqual("ifsi", m.TypeTags);
            Assert.AreEqual(7, m.Int(0));
            Assert.AreEqual(0.5f, m.Float(1));
            Assert.AreEqual("Neck", m.Str(2));
            Assert.AreEqual(-3, m.Int(3));
        }

        [Test]
        public void BigEndianBytesAreDecoded()
        {
            // "/x\0\0" ",if\0" 0x00000102 0x3F800000 (1.0f)
            byte[] d = { 0x2F, 0x78, 0, 0, 0x2C, 0x69, 0x66, 0, 0, 0, 1, 2, 0x3F, 0x80, 0, 0 };
            Assert.AreEqual(OscError.None, Parse(d));
            Assert.AreEqual(258, packet[0].Int(0));
            Assert.AreEqual(1.0f, packet[0].Float(1));
        }

        [Test]
        public void StringPaddingOfEveryLength()
        {
            // Lengths 0..8 exercise 1–4 bytes of NUL padding.
            for (int len = 0; len <= 8; len++)
            {
                string s = new string('x', len);
                Assert.AreEqual(OscError.None, Parse(OscBuilder.Message("/s", s, 5)), "len " + len);
                Assert.AreEqual(s, packet[0].Str(0));
                Assert.AreEqual(5, packet[0].Int(1));
            }
        }

        [Test]
        public void ParsesBundleAndNestedBundles()
        {
            byte[] inner = OscBuilder.Bundle(2, OscBuilder.Message("/in", 2));
            byte[] d = OscBuilder.Bundle(0x0123456789ABCDEFUL, OscBuilder.Message("/one", 1), inner, OscBuilder.Message("/three", 3f));
            Assert.AreEqual(OscError.None, Parse(d));
            Assert.IsTrue(packet.IsBundle);
            Assert.AreEqual(0x0123456789ABCDEFUL, packet.TimeTag, "outer time tag");
            Assert.AreEqual(3, packet.Count);
            Assert.AreEqual("/one", packet[0].Address);
            Assert.AreEqual("/in", packet[1].Address);
            Assert.AreEqual(2, packet[1].Int(0));
            Assert.AreEqual("/three", packet[2].Address);
        }

        [Test]
        public void EmptyTypeTagsMeanNoArguments()
        {
            Assert.AreEqual(OscError.None, Parse(OscBuilder.Message("/VMC/Ext/Blend/Apply")));
            Assert.AreEqual(0, packet[0].ArgCount);
            Assert.AreEqual("", packet[0].TypeTags);
        }

        [Test]
        public void BundlesNestedFourDeepAreAcceptedFiveRefused()
        {
            byte[] b = OscBuilder.Message("/m", 1);
            for (int depth = 1; depth <= 4; depth++) b = OscBuilder.Bundle(1, b);
            Assert.AreEqual(OscError.None, Parse(b));
            Assert.AreEqual(OscError.BundleTooDeep, Parse(OscBuilder.Bundle(1, b)));
        }

        [Test]
        public void RejectsLengthNotMultipleOf4AndEmpty()
        {
            byte[] d = OscBuilder.Concat(OscBuilder.Message("/a", 1), new byte[] { 0, 0 });
            Assert.AreEqual(OscError.LengthNotMultipleOf4, Parse(d));
            Assert.AreEqual(OscError.Empty, Parse(new byte[0]));
        }

        [Test]
        public void RejectsTruncatedArguments()
        {
            byte[] full = OscBuilder.Message("/a", 1, 2f);
            byte[] cut = new byte[full.Length - 4];
            System.Array.Copy(full, cut, cut.Length);
            Assert.AreEqual(OscError.TruncatedArgument, Parse(cut));
            // Tags promise a string the payload lacks.
            Assert.AreEqual(OscError.TruncatedArgument, Parse(OscBuilder.RawMessage("/a", ",s", OscBuilder.I32(0x41424344))));
            // More payload than the tags describe.
            Assert.AreEqual(OscError.TruncatedArgument, Parse(OscBuilder.RawMessage("/a", ",i", OscBuilder.Concat(OscBuilder.I32(1), OscBuilder.I32(2)))));
        }

        [Test]
        public void RejectsWrongTypeTags()
        {
            string detail;
            byte[] d = OscBuilder.RawMessage("/a", ",d", new byte[8]);
            Assert.AreEqual(OscError.UnsupportedTypeTag, OscParser.Parse(d, 0, d.Length, packet, out detail));
            StringAssert.Contains("'d'", detail);
            Assert.AreEqual(OscError.UnsupportedTypeTag, Parse(OscBuilder.RawMessage("/a", ",T", new byte[0])));
            // No type tag string at all.
            Assert.AreEqual(OscError.MissingTypeTags, Parse(OscBuilder.Concat(OscBuilder.RawMessage("/a", "x", new byte[0]))));
        }

        [Test]
        public void RejectsBadAddressAndUnterminatedString()
        {
            Assert.AreEqual(OscError.BadAddress, Parse(OscBuilder.Message("a", 1)));
            Assert.AreEqual(OscError.UnterminatedString, Parse(new byte[] { 0x2F, 0x61, 0x62, 0x63 }));
        }

        [Test]
        public void RejectsTruncatedBundles()
        {
            byte[] a = OscBuilder.Message("/a", 1);
            byte[] good = OscBuilder.Bundle(1, a, OscBuilder.Message("/b", 2));
            for (int len = 8; len < good.Length; len += 4)
            {
                // Cut at an element boundary the rest is a valid, shorter bundle: only the
                // header's message count can tell (FrameAssemblerTests).
                if (len == 16 || len == 16 + 4 + a.Length) continue;
                var d = new byte[len];
                System.Array.Copy(good, d, len);
                Assert.AreNotEqual(OscError.None, Parse(d), "cut to " + len + " bytes");
            }
            // "#bundle\0" and half a time tag.
            Assert.AreEqual(OscError.TruncatedBundle, Parse(new byte[] { 0x23, 0x62, 0x75, 0x6E, 0x64, 0x6C, 0x65, 0, 0, 0, 0, 0 }));
        }

        [Test]
        public void RejectsBadElementSizes()
        {
            byte[] msg = OscBuilder.Message("/a", 1);
            byte[] head = OscBuilder.Bundle(1);
            Assert.AreEqual(OscError.BadBundleElementSize, Parse(OscBuilder.Concat(head, OscBuilder.I32(0))));
            Assert.AreEqual(OscError.BadBundleElementSize, Parse(OscBuilder.Concat(head, OscBuilder.I32(-8), msg)));
            Assert.AreEqual(OscError.BadBundleElementSize, Parse(OscBuilder.Concat(head, OscBuilder.I32(6), msg)));
            Assert.AreEqual(OscError.TruncatedBundle, Parse(OscBuilder.Concat(head, OscBuilder.I32(msg.Length + 4), msg)));
            Assert.AreEqual(OscError.TruncatedBundle, Parse(OscBuilder.Concat(head, OscBuilder.I32(0x7FFFFFFC), msg)));
        }

        [Test]
        public void GarbageNeverThrows()
        {
            var rng = new System.Random(1234);
            byte[] valid = OscBuilder.Bundle(1, OscBuilder.Header(OscBuilder.Ns + "/frame", 1, 0.1f, 0, 1, 1, 5), OscBuilder.ArkitArray(0.2f));
            int rejected = 0;
            for (int k = 0; k < 20000; k++)
            {
                byte[] d;
                if (k % 2 == 0)
                {
                    d = new byte[4 * rng.Next(0, 40)];
                    rng.NextBytes(d);
                }
                else
                {
                    d = (byte[])valid.Clone();
                    for (int j = 0; j < 3; j++) d[rng.Next(d.Length)] = (byte)rng.Next(256);
                }
                if (Parse(d) != OscError.None) rejected++;
            }
            Assert.Greater(rejected, 10000);
        }
    }
}
