using System;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    /// <summary>PROTOCOL §6 checked on what a viewer sees: where the face points and which side rises.</summary>
    [TestFixture]
    public class CoordinateTests
    {
        const float Theta = 0.3f;
        const float Eps = 1e-6f;
        static readonly Vec3 Forward = new Vec3(0, 0, 1);            // face direction, both frames
        static readonly Vec3 SubjectLeftUnity = new Vec3(-1, 0, 0);  // Unity: subject's left is −X

        static void Near(Vec3 want, Vec3 got, string what)
        {
            Assert.AreEqual(want.X, got.X, Eps, what + " x");
            Assert.AreEqual(want.Y, got.Y, Eps, what + " y");
            Assert.AreEqual(want.Z, got.Z, Eps, what + " z");
        }

        [Test]
        public void NodStaysAboutX_FacePitchesDown()
        {
            Quat q = FlameToUnity.Rotation(new Vec3(Theta, 0, 0));
            Near(new Vec3(Theta, 0, 0), q.ToAxisAngle(), "axis-angle");
            Vec3 f = q.Rotate(Forward);
            Near(new Vec3(0, -(float)Math.Sin(Theta), (float)Math.Cos(Theta)), f, "face direction");
            Assert.Less(f.Y, 0, "the face looks down");
        }

        [Test]
        public void TurnToSubjectsLeftBecomesMinusY()
        {
            Quat q = FlameToUnity.Rotation(new Vec3(0, Theta, 0));
            Near(new Vec3(0, -Theta, 0), q.ToAxisAngle(), "axis-angle");
            Vec3 f = q.Rotate(Forward);
            Assert.Less(f.X, 0, "the face turns toward −X, the subject's left in Unity");
            Assert.AreEqual(Math.Sin(Theta), Vec3.Dot(f, SubjectLeftUnity), Eps);
        }

        [Test]
        public void TiltLeftSideUpBecomesMinusZ()
        {
            Quat q = FlameToUnity.Rotation(new Vec3(0, 0, Theta));
            Near(new Vec3(0, 0, -Theta), q.ToAxisAngle(), "axis-angle");
            Vec3 leftEar = q.Rotate(SubjectLeftUnity);
            Assert.Greater(leftEar.Y, 0, "the subject's left side goes up");
            Assert.AreEqual(Math.Sin(Theta), leftEar.Y, Eps);
        }

        [Test]
        public void QuaternionRuleMatchesAxisAngleRule()
        {
            var v = new Vec3(0.2f, -0.5f, 0.7f);
            Quat a = FlameToUnity.Quaternion(Quat.FromAxisAngle(v));
            Quat b = FlameToUnity.Rotation(v);
            Assert.Less(Quat.Angle(a, b), 1e-6f);
            Assert.AreEqual(-1f, FlameToUnity.Position(new Vec3(1, 2, 3)).X);
        }

        /// <summary>R_unity = M R_flame M for random rotations and points (M mirrors x).</summary>
        [Test]
        public void ConversionIsTheMirrorConjugate()
        {
            var rng = new Random(3);
            Func<float> r = () => (float)(rng.NextDouble() * 2 - 1);
            for (int k = 0; k < 1000; k++)
            {
                var v = new Vec3(r() * 2, r() * 2, r() * 2);
                var p = new Vec3(r(), r(), r());
                Vec3 inFlame = Quat.FromAxisAngle(v).Rotate(p);
                Vec3 inUnity = FlameToUnity.Rotation(v).Rotate(FlameToUnity.Position(p));
                Near(FlameToUnity.Position(inFlame), inUnity, "point " + k);
            }
        }

        [Test]
        public void QuatBasics()
        {
            Quat q = Quat.FromAxisAngle(new Vec3(0, (float)(Math.PI / 2), 0));
            Near(new Vec3(1, 0, 0), q.Rotate(Forward), "Unity: 90° about +Y turns forward to +X");
            Quat composed = q * q.Inverse();
            Assert.Less(Quat.Angle(composed, Quat.Identity), 1e-6f);
            Quat half = Quat.Slerp(Quat.Identity, q, 0.5f);
            Assert.AreEqual(Math.PI / 4, Quat.Angle(Quat.Identity, half), 1e-5);
            Near(new Vec3(0, 0, 0), Quat.Identity.ToAxisAngle(), "identity");
        }

        [Test]
        public void BoneRetargetIsIdentityForNormalisedBones()
        {
            Quat q = FlameToUnity.Rotation(new Vec3(0.1f, 0.2f, 0.3f));
            Assert.Less(Quat.Angle(q, BoneRetarget.Identity.LocalRotation(q)), 1e-6f);
        }

        /// <summary>
        /// A bone with arbitrary rest axes under a rotated parent (say a Blender-style rig):
        /// after retargeting, its orientation in the avatar is q · rest, as for a normalised bone.
        /// </summary>
        [Test]
        public void BoneRetargetRespectsRestAxes()
        {
            Quat parent = Quat.FromAxisAngle(new Vec3(0.4f, -0.2f, 0.1f));             // parent in the avatar
            Quat restLocal = Quat.FromAxisAngle(new Vec3(0, 0, (float)(Math.PI / 2)));
            Quat restInAvatar = parent * restLocal;
            var bone = new BoneRetarget(restLocal, restInAvatar);
            foreach (Vec3 v in new[] { new Vec3(Theta, 0, 0), new Vec3(0, Theta, 0), new Vec3(0.1f, 0.2f, -0.3f) })
            {
                Quat q = FlameToUnity.Rotation(v);
                Quat inAvatar = parent * bone.LocalRotation(q);
                Assert.Less(Quat.Angle(inAvatar, q * restInAvatar), 1e-6f, v.ToString());
            }
            Assert.Less(Quat.Angle(bone.LocalRotation(Quat.Identity), restLocal), 1e-6f, "no motion keeps the rest pose");
        }

        [Test]
        public void HeadPoseFromEitherProfile()
        {
            var flame = new FaceFrame { Neck = new Vec3(0, Theta, 0), Fields = FrameFields.Neck };
            Quat q;
            Assert.IsTrue(HeadPose.TryGetHead(flame, out q));
            Assert.AreEqual(-Theta, q.ToAxisAngle().Y, Eps);
            Assert.IsFalse(HeadPose.TryGetNeck(flame, out q));
            var vmc = new FaceFrame { HeadBone = new Quat(0, 0.1f, 0, 0.995f), Fields = FrameFields.HeadBone };
            Assert.IsTrue(HeadPose.TryGetHead(vmc, out q));
            Assert.AreEqual(0.1f, q.Y, "VMC bones are used as they are");
        }
    }
}
