using NUnit.Framework;
using static Facecast.Receiver.Tests.OscBuilder;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class FrameAssemblerTests
    {
        const string H = Ns + "/frame";
        const string VmcH = FrameContentDecoder.VmcHeaderAddress;

        static byte[] Val(string name, float v) { return Message("/VMC/Ext/Blend/Val", name, v); }
        static byte[] Bone(string name, float qx, float qy, float qz, float qw)
        {
            return Message("/VMC/Ext/Bone/Pos", name, 0f, 0.1f, 0f, qx, qy, qz, qw);
        }

        [Test]
        public void SinglePartArkitFrame()
        {
            var h = new AssemblyHarness();
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(12, 77, 0.25f), 3.5));
            FaceFrame f = h.Output;
            Assert.AreEqual(12, f.Index);
            Assert.AreEqual(12 / 30f, f.Time);
            Assert.AreEqual(77, f.Stream);
            Assert.IsTrue(f.HasStream);
            Assert.AreEqual(3.5, f.ArrivalTime);
            Assert.AreEqual(FaceFrame.AllWeights, f.WeightMask);
            for (int i = 0; i < 52; i++) Assert.AreEqual(0.25f + i * 0.001f, f.Weights[i]);
            Assert.AreEqual(1, h.Stats.Frames);
            Assert.AreEqual(1, h.Stats.Streams);
        }

        [Test]
        public void TwoPartVmcFrameInAnyOrder()
        {
            var h = new AssemblyHarness(FacecastProfile.Vmc);
            byte[] p0 = Bundle(9, Header(VmcH, 4, 4 / 30f, 0, 2, 4, 3), Message("/VMC/Ext/OK", 1),
                Bone("Neck", 0, 0, 0, 1), Bone("Head", 0.1f, 0.2f, 0.3f, 0.9f), Val("EyeBlinkLeft", 0.5f));
            byte[] p1 = Bundle(9, Header(VmcH, 4, 4 / 30f, 1, 2, 3, 3), Val("JawOpen", 0.75f),
                Val("joy", 1f), Message("/VMC/Ext/Blend/Apply"));
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(p1));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(p0));
            FaceFrame f = h.Output;
            Assert.AreEqual(0.5f, f.Weights[0]);
            Assert.AreEqual(0.75f, f.Weights[ArkitNames.IndexOf("jawOpen")]);
            Assert.AreEqual((1UL << 0) | (1UL << 17), f.WeightMask);
            Assert.IsTrue(f.Has(FrameFields.Apply | FrameFields.NeckBone | FrameFields.HeadBone));
            Assert.AreEqual(0.2f, f.HeadBone.Y);
            Assert.AreEqual(0.1f, f.NeckBonePosition.Y);
            Assert.AreEqual(1, h.Stats.UnmappedNames, "'joy' is no ARKit shape");
        }

        [Test]
        public void TruncatedBundleIsDetectedByCount()
        {
            var h = new AssemblyHarness();
            byte[] d = Bundle(1, Header(H, 0, 0f, 0, 1, 2, 1), ArkitArray(0.1f));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(d));
            Assert.AreEqual(RejectReason.CountMismatch, h.LastReject);
            Assert.AreEqual(1, h.Stats.Rejected(RejectReason.CountMismatch));
        }

        [Test]
        public void UnbundledFrame()
        {
            var h = new AssemblyHarness(FacecastProfile.Flame);
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Header(H, 5, 5 / 30f, 0, 3, 0, 8)));
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(ArkitArray(0.3f)));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(Message(Ns + "/neck", 0.1f, -0.2f, 0.3f)));
            Assert.AreEqual(5, h.Output.Index);
            Assert.AreEqual(0.3f, h.Output.Weights[0]);
            Assert.AreEqual(-0.2f, h.Output.Neck.Y);
            // A bare message with no frame open.
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(ArkitArray(0.3f)));
            Assert.AreEqual(RejectReason.MissingHeader, h.LastReject);
        }

        [Test]
        public void UnbundledFrameCutShortByTheNextHeaderIsIncomplete()
        {
            var h = new AssemblyHarness();
            h.Feed(Header(H, 1, 1 / 30f, 0, 3, 0, 8));
            h.Feed(ArkitArray(0.3f));
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Header(H, 2, 2 / 30f, 0, 2, 0, 8)));
            Assert.AreEqual(1, h.Stats.Incomplete);
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitArray(0.4f)));
            Assert.AreEqual(2, h.Output.Index);
        }

        [Test]
        public void NewStreamSupersedesTheOldOne()
        {
            var h = new AssemblyHarness();
            // Stream 100: frame 10 waits for its second part.
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Bundle(1, Header(H, 10, 10 / 30f, 0, 2, 1, 100), ArkitArray(0.1f))));
            // Stream 200 starts: frame 0.
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(0, 200, 0.5f)));
            Assert.AreEqual(1, h.Stats.Incomplete, "the replaced stream's waiting frame is dropped");
            // Late datagrams of stream 100 (its paced tail) are refused, never mixed in.
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(Bundle(1, Header(H, 10, 10 / 30f, 1, 2, 1, 100), Message(Ns + "/neck", 0f, 0f, 0f))));
            Assert.AreEqual(RejectReason.Superseded, h.LastReject);
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(ArkitFrame(11, 100, 0.1f)));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(1, 200, 0.5f)));
            Assert.AreEqual(2, h.Stats.Rejected(RejectReason.Superseded));
            Assert.AreEqual(2, h.Stats.Streams);
            // A third stream supersedes 200 too; 100 stays refused.
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(0, 300, 0.5f)));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(ArkitFrame(2, 200, 0.5f)));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(ArkitFrame(12, 100, 0.5f)));
            Assert.AreEqual(3, h.Stats.Streams);
        }

        [Test]
        public void SameIndexInANewStreamIsANewFrame()
        {
            var h = new AssemblyHarness();
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(0, 1, 0.1f)));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(0, 2, 0.2f)));
            Assert.AreEqual(0.2f, h.Output.Weights[0]);
        }

        [Test]
        public void UnbundledMessagesOfASupersededStreamAreRefused()
        {
            var h = new AssemblyHarness();
            h.Feed(Header(H, 0, 0f, 0, 2, 0, 1));
            h.Feed(ArkitArray(0.1f));
            h.Feed(Header(H, 0, 0f, 0, 2, 0, 2));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(Header(H, 1, 1 / 30f, 0, 2, 0, 1)));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(ArkitArray(0.1f)));
            Assert.AreEqual(RejectReason.Superseded, h.LastReject);
        }

        [Test]
        public void HeaderWithoutStreamIdIsAccepted()
        {
            var h = new AssemblyHarness();
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(Bundle(1, Header(H, 3, 0.1f, 0, 1, 1, null), ArkitArray(0f))));
            Assert.IsFalse(h.Output.HasStream);
        }

        [Test]
        public void PerShapeNamesIgnoreCase()
        {
            var h = new AssemblyHarness();
            byte[] d = Bundle(1, Header(H, 0, 0f, 0, 1, 3, 1), Message(Ns + "/arkit/JAWOPEN", 0.5f),
                Message(Ns + "/arkit/EyeBlinkLeft", 0.25f), Message(Ns + "/arkit/Blink_L", 1f));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(d));
            Assert.AreEqual(0.5f, h.Output.Weights[17]);
            Assert.AreEqual(0.25f, h.Output.Weights[0]);
            Assert.AreEqual((1UL << 17) | 1UL, h.Output.WeightMask);
            Assert.AreEqual(1, h.Stats.UnmappedNames);

            byte[] dup = Bundle(1, Header(H, 1, 0f, 0, 1, 2, 1), Message(Ns + "/arkit/jawOpen", 0.5f), Message(Ns + "/arkit/JawOpen", 0.5f));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(dup));
            Assert.AreEqual(RejectReason.DuplicateShape, h.LastReject);
        }

        [Test]
        public void ShapeRepeatedAcrossPartsIsRefused()
        {
            var h = new AssemblyHarness();
            h.Feed(Bundle(1, Header(H, 0, 0f, 0, 2, 1, 1), Message(Ns + "/arkit/jawOpen", 0.5f)));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(Bundle(1, Header(H, 0, 0f, 1, 2, 1, 1), Message(Ns + "/arkit/jawOpen", 0.5f))));
            Assert.AreEqual(RejectReason.DuplicateShape, h.LastReject);
        }

        [Test]
        public void FlameGroups()
        {
            var h = new AssemblyHarness(FacecastProfile.Flame);
            byte[] d = Bundle(1, Header(H, 0, 0f, 0, 1, 5, 1), Message(Ns + "/jaw", 0.2f, 0f, 0f),
                Message(Ns + "/global", 0f, 0.1f, 0f), Message(Ns + "/neck", 0.3f, 0f, 0f),
                Message(Ns + "/eyes", 1f, 2f, 3f, 4f, 5f, 6f), Message(Ns + "/expression", 1f, 2f));
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(d));
            FaceFrame f = h.Output;
            Assert.IsTrue(f.Has(FrameFields.Jaw | FrameFields.Global | FrameFields.Neck | FrameFields.Eyes));
            Assert.AreEqual(0.2f, f.Jaw.X);
            Assert.AreEqual(0.1f, f.Global.Y);
            Assert.AreEqual(0.3f, f.Neck.X);
            Assert.AreEqual(6f, f.RightEye.Z);
            Assert.AreEqual(0UL, f.WeightMask);
            Assert.AreEqual(1, h.Stats.IgnoredMessages);
        }

        [Test]
        public void WrongArgumentsAreRefusedWithAReason()
        {
            var h = new AssemblyHarness();
            var args51 = new object[51];
            for (int i = 0; i < 51; i++) args51[i] = 0f;
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message(Ns + "/arkit", args51)), RejectReason.BadArguments);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message(Ns + "/neck", 0f, 0f, 1)), RejectReason.BadArguments);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message(Ns + "/neck", 0f, float.NaN, 0f)), RejectReason.NonFinite);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message(Ns + "/arkit/jawOpen", float.PositiveInfinity)), RejectReason.NonFinite);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message(Ns + "/tail", 0f)), RejectReason.UnknownAddress);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 1, 1, 1), Message("/elsewhere/arkit", 0f)), RejectReason.UnknownAddress);
            Expect(h, Bundle(1, Message(H, 0, 0f, 0, 1), ArkitArray(0f)), RejectReason.BadHeader);
            Expect(h, Bundle(1, Message(H, 0, 0f, 0, 1, 1, 2f), ArkitArray(0f)), RejectReason.BadHeader);
            Expect(h, Bundle(1, Header(H, 0, 0f, 2, 2, 1, 1), ArkitArray(0f)), RejectReason.BadHeader);
            Expect(h, Bundle(1, Header(H, 0, 0f, 0, 321, 1, 1), ArkitArray(0f)), RejectReason.BadHeader);
            Expect(h, Bundle(1, Header(H, 0, float.NaN, 0, 1, 1, 1), ArkitArray(0f)), RejectReason.NonFinite);
            Expect(h, Bundle(1, ArkitArray(0f)), RejectReason.MissingHeader);
            Expect(h, Bundle(1), RejectReason.MissingHeader);
            Expect(h, Bundle(1, Header("/facecast/other/frame", 0, 0f, 0, 1, 1, 1), ArkitArray(0f)), RejectReason.OtherNamespace);
            Assert.AreEqual(0, h.Stats.Frames);
            Assert.AreEqual(14, h.Stats.RejectedTotal);
            StringAssert.Contains("OtherNamespace", h.Stats.LastReject);
            // And the assembler still works afterwards.
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(ArkitFrame(1, 1, 0f)));
        }

        [Test]
        public void VmcRefusals()
        {
            var h = new AssemblyHarness(FacecastProfile.Vmc);
            Expect(h, Bundle(1, Header(VmcH, 0, 0f, 0, 1, 1, 1), Message("/VMC/Ext/Blend/Val", "JawOpen", 1)), RejectReason.BadArguments);
            Expect(h, Bundle(1, Header(VmcH, 0, 0f, 0, 1, 1, 1), Bone("Head", 0, 0, 0, 0)), RejectReason.BadRotation);
            Expect(h, Bundle(1, Header(VmcH, 0, 0f, 0, 1, 1, 1), Message("/other", 1f)), RejectReason.UnknownAddress);
            Expect(h, Bundle(1, Header(VmcH, 0, 0f, 0, 1, 2, 1), Val("JawOpen", 1f), Val("jawopen", 1f)), RejectReason.DuplicateShape);
            // Other VMC traffic and bones are valid but unused.
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(Bundle(1, Header(VmcH, 0, 0f, 0, 1, 3, 1),
                Bone("Hips", 0, 0, 0, 1), Message("/VMC/Ext/Root/Pos", "root", 0f, 0f, 0f, 0f, 0f, 0f, 1f), Val("JawOpen", 1f))));
            Assert.AreEqual(2, h.Stats.IgnoredMessages);
            Assert.IsFalse(h.Output.Has(FrameFields.HeadBone));
        }

        [Test]
        public void DuplicatePartsAndRepeatsOfCompleteFrames()
        {
            var h = new AssemblyHarness();
            byte[] p0 = Bundle(1, Header(H, 7, 0.2f, 0, 2, 1, 1), ArkitArray(0.1f));
            byte[] p1 = Bundle(1, Header(H, 7, 0.2f, 1, 2, 1, 1), Message(Ns + "/neck", 0f, 0f, 0f));
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(p0));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(p0));
            Assert.AreEqual(RejectReason.DuplicatePart, h.LastReject);
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(p1));
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(p1), "a repeated part of a finished frame must not open a new one");
            Assert.AreEqual(RejectReason.DuplicatePart, h.LastReject);
            Assert.AreEqual(0, h.Stats.Incomplete);
        }

        [Test]
        public void AtMostEightFramesWait()
        {
            var h = new AssemblyHarness();
            for (int k = 0; k < 9; k++)
                Assert.AreEqual(AssemblyResult.Pending, h.Feed(Bundle(1, Header(H, k, k / 30f, 0, 2, 1, 1), ArkitArray(0f))));
            Assert.AreEqual(1, h.Stats.Incomplete, "frame 0, the first to start, was evicted");
            // Frame 0's second part now opens a new frame that cannot complete...
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Bundle(1, Header(H, 0, 0f, 1, 2, 1, 1), Message(Ns + "/neck", 0f, 0f, 0f))));
            // ...while frame 8 still completes.
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(Bundle(1, Header(H, 8, 8 / 30f, 1, 2, 1, 1), Message(Ns + "/neck", 0f, 0f, 0f))));
            Assert.AreEqual(8, h.Output.Index);
        }

        [Test]
        public void DisagreeingPartReplacesTheWaitingFrame()
        {
            var h = new AssemblyHarness();
            h.Feed(Bundle(1, Header(H, 3, 0.1f, 0, 3, 1, 1), ArkitArray(0f)));
            // Same index, two parts instead of three: another frame, which replaces it.
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Bundle(1, Header(H, 3, 0.1f, 0, 2, 1, 1), ArkitArray(0.5f))));
            Assert.AreEqual(1, h.Stats.Incomplete);
            Assert.AreEqual(AssemblyResult.Complete, h.Feed(Bundle(1, Header(H, 3, 0.1f, 1, 2, 1, 1), Message(Ns + "/neck", 0f, 0f, 0f))));
            Assert.AreEqual(0.5f, h.Output.Weights[0]);
            // A different time tag is a different frame too.
            h.Feed(Bundle(5, Header(H, 4, 0.2f, 0, 2, 1, 1), ArkitArray(0f)));
            Assert.AreEqual(AssemblyResult.Pending, h.Feed(Bundle(6, Header(H, 4, 0.2f, 1, 2, 1, 1), Message(Ns + "/neck", 0f, 0f, 0f))));
            Assert.AreEqual(2, h.Stats.Incomplete);
        }

        static void Expect(AssemblyHarness h, byte[] d, RejectReason r)
        {
            Assert.AreEqual(AssemblyResult.Rejected, h.Feed(d), "expected " + r);
            Assert.AreEqual(r, h.LastReject, h.Assembler.LastRejectDetail);
        }
    }
}
