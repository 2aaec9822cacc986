using System.Collections.Generic;
using NUnit.Framework;

namespace Facecast.Receiver.Tests
{
    [TestFixture]
    public class BlendshapeMapTests
    {
        sealed class RecordingSink : IBlendshapeSink
        {
            public readonly Dictionary<int, float> Set = new Dictionary<int, float>();
            public void SetBlendShapeWeight(int index, float weight) { Set[index] = weight; }
        }

        static List<string> AllNames(System.Func<int, string> name)
        {
            var l = new List<string>();
            for (int i = 0; i < 52; i++) l.Add(name(i));
            return l;
        }

        [Test]
        public void ArkitCamelCaseMapsAll52()
        {
            var names = AllNames(ArkitNames.Name);
            names.Reverse();   // mesh order differs from ARKit order
            var map = new BlendshapeMap(names);
            Assert.AreEqual(52, map.MatchedCount);
            for (int i = 0; i < 52; i++) Assert.AreEqual(51 - i, map.MeshIndex(i));
        }

        [Test]
        public void PerfectSyncPascalCaseAndPrefixes()
        {
            var map = new BlendshapeMap(AllNames(ArkitNames.PerfectSyncName));
            Assert.AreEqual(52, map.MatchedCount);
            Assert.AreEqual("JawOpen", ArkitNames.PerfectSyncName(17));

            var prefixed = new BlendshapeMap(AllNames(i => "blendShape1." + ArkitNames.Name(i)));
            Assert.AreEqual(52, prefixed.MatchedCount);
            Assert.AreEqual(17, prefixed.MeshIndex(17));
        }

        [Test]
        public void SeparatorsAndSideSuffixes()
        {
            var mesh = new List<string> { "Basis", "Eye_Blink_L", "eye_blink_r", "Face.jaw-open", "Mouth Smile L", "cheekPuff_extra" };
            var map = new BlendshapeMap(mesh);
            Assert.AreEqual(1, map.MeshIndex(ArkitNames.IndexOf("eyeBlinkLeft")));
            Assert.AreEqual(2, map.MeshIndex(ArkitNames.IndexOf("eyeBlinkRight")));
            Assert.AreEqual(3, map.MeshIndex(ArkitNames.IndexOf("jawOpen")));
            Assert.AreEqual(4, map.MeshIndex(ArkitNames.IndexOf("mouthSmileLeft")));
            Assert.AreEqual(-1, map.MeshIndex(ArkitNames.IndexOf("cheekPuff")), "no loose substring matches");
            Assert.AreEqual(4, map.MatchedCount);
            Assert.Contains("tongueOut", (System.Collections.ICollection)map.Unmatched);
        }

        [Test]
        public void ExactNameWinsOverPrefixedDuplicate()
        {
            var mesh = new List<string> { "blendShape1.jawOpen", "JawOpen" };
            var map = new BlendshapeMap(mesh);
            Assert.AreEqual(1, map.MeshIndex(17));
        }

        [Test]
        public void OverridesWinAndCanDisable()
        {
            var mesh = new List<string> { "jawOpen", "MTH_A", "eyeBlinkLeft" };
            var overrides = new Dictionary<string, string>
            {
                { "JawOpen", "MTH_A" },        // ARKit side ignores case
                { "eyeBlinkLeft", "" },        // leave unmapped
                { "noSuchShape", "jawOpen" },  // warned, ignored
                { "tongueOut", "Tongue" },     // mesh lacks it: warned
            };
            var map = new BlendshapeMap(mesh, overrides);
            Assert.AreEqual(1, map.MeshIndex(17));
            Assert.AreEqual(-1, map.MeshIndex(0));
            Assert.AreEqual(1, map.MatchedCount);
            Assert.AreEqual(2, map.Warnings.Count);
        }

        [Test]
        public void AppliesTimes100OnlyForPresentWeights()
        {
            var map = new BlendshapeMap(new List<string> { "mouthClose", "jawOpen", "eyeBlinkLeft" });
            var f = new FaceFrame();
            f.SetWeight(17, 0.25f);
            f.SetWeight(0, 1f);
            var sink = new RecordingSink();
            Assert.AreEqual(2, map.Apply(f, sink));
            Assert.AreEqual(25f, sink.Set[1]);
            Assert.AreEqual(100f, sink.Set[2]);
            Assert.IsFalse(sink.Set.ContainsKey(0), "mouthClose was not in the frame");
            Assert.AreEqual(BlendshapeMap.UnityWeightScale, 100f);
        }

        [Test]
        public void NormalizeExamples()
        {
            Assert.AreEqual("jawOpen", BlendshapeMap.Normalize("blendShape1.jawOpen"));
            Assert.AreEqual("EyeBlinkLeft", BlendshapeMap.Normalize("Eye_Blink_L"));
            Assert.AreEqual("mouthsmileRight", BlendshapeMap.Normalize("mouth-smile-R"), "case is left to the ignore-case lookup");
        }
    }
}
