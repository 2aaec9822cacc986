using System;
using System.Collections.Generic;
using System.Text;

namespace Facecast.Receiver
{
    /// <summary>
    /// Maps the ARKit-52 slots to a mesh's blendshape indices from the mesh's blendshape names.
    /// A slot matches, in order of preference:
    /// <list type="number">
    /// <item>a user override (ARKit name → mesh name; an empty mesh name leaves the slot unmapped),</item>
    /// <item>a mesh name equal to the ARKit name ignoring case (ARKit camelCase, Perfect Sync PascalCase),</item>
    /// <item>the same after dropping an exporter prefix up to the last '.' (<c>blendShape1.jawOpen</c>,
    /// <c>Face.JawOpen</c>), '_' '-' ' ' separators, and an <c>_L</c>/<c>_R</c> ending read as Left/Right
    /// (<c>Eye_Blink_L</c>).</item>
    /// </list>
    /// Each mesh shape is driven by at most one ARKit slot unless an override says otherwise.
    /// </summary>
    public sealed class BlendshapeMap
    {
        readonly int[] meshIndex = new int[ArkitNames.Count];
        readonly List<string> unmatched = new List<string>();

        /// <summary>Unity's SetBlendShapeWeight takes 0–100; facecast sends 0–1.</summary>
        public const float UnityWeightScale = 100f;

        public BlendshapeMap(IList<string> meshShapeNames, IDictionary<string, string> overrides = null)
        {
            for (int i = 0; i < meshIndex.Length; i++) meshIndex[i] = -1;
            var claimed = new bool[meshShapeNames.Count];

            if (overrides != null)
            {
                foreach (KeyValuePair<string, string> o in overrides)
                {
                    int slot = ArkitNames.IndexOf(o.Key);
                    if (slot < 0)
                    {
                        Warnings.Add("override for unknown ARKit name '" + o.Key + "'");
                        continue;
                    }
                    overridden[slot] = true;
                    if (string.IsNullOrEmpty(o.Value)) continue;
                    int m = FindExact(meshShapeNames, o.Value);
                    if (m < 0)
                    {
                        Warnings.Add("override " + o.Key + " -> '" + o.Value + "': the mesh has no such blendshape");
                        continue;
                    }
                    meshIndex[slot] = m;
                    claimed[m] = true;
                }
            }

            // Exact names first, so "JawOpen" beats "blendShape1.jawOpen" on a mesh with both.
            for (int m = 0; m < meshShapeNames.Count; m++)
            {
                int slot = ArkitNames.IndexOf(meshShapeNames[m]);
                if (slot >= 0 && !overridden[slot] && meshIndex[slot] < 0 && !claimed[m])
                {
                    meshIndex[slot] = m;
                    claimed[m] = true;
                }
            }
            for (int m = 0; m < meshShapeNames.Count; m++)
            {
                if (claimed[m]) continue;
                int slot = ArkitNames.IndexOf(Normalize(meshShapeNames[m]));
                if (slot >= 0 && !overridden[slot] && meshIndex[slot] < 0)
                {
                    meshIndex[slot] = m;
                    claimed[m] = true;
                }
            }
            for (int i = 0; i < meshIndex.Length; i++)
                if (meshIndex[i] < 0) unmatched.Add(ArkitNames.Name(i));
        }

        /// <summary>Mesh blendshape index of ARKit slot <paramref name="arkitIndex"/>, or -1.</summary>
        public int MeshIndex(int arkitIndex) { return meshIndex[arkitIndex]; }

        public int MatchedCount { get { return ArkitNames.Count - unmatched.Count; } }

        /// <summary>ARKit names with no blendshape on this mesh.</summary>
        public IList<string> Unmatched { get { return unmatched; } }

        /// <summary>Overrides that could not be used (unknown ARKit name, missing mesh shape).</summary>
        public readonly List<string> Warnings = new List<string>();

        readonly bool[] overridden = new bool[ArkitNames.Count];

        /// <summary>Sets every mapped weight the frame carries, times <paramref name="scale"/> (100 for Unity).</summary>
        public int Apply(FaceFrame frame, IBlendshapeSink sink, float scale = UnityWeightScale)
        {
            int set = 0;
            for (int i = 0; i < ArkitNames.Count; i++)
            {
                int m = meshIndex[i];
                if (m < 0 || !frame.HasWeight(i)) continue;
                sink.SetBlendShapeWeight(m, frame.Weights[i] * scale);
                set++;
            }
            return set;
        }

        static int FindExact(IList<string> names, string wanted)
        {
            for (int i = 0; i < names.Count; i++)
                if (names[i] == wanted) return i;
            for (int i = 0; i < names.Count; i++)
                if (string.Equals(names[i], wanted, StringComparison.OrdinalIgnoreCase)) return i;
            return -1;
        }

        /// <summary>The name reduced to the form ArkitNames.IndexOf matches; see the class summary.</summary>
        public static string Normalize(string meshName)
        {
            string s = meshName;
            int dot = s.LastIndexOf('.');
            if (dot >= 0 && dot < s.Length - 1) s = s.Substring(dot + 1);
            string lower = s.ToLowerInvariant();
            string side = null;
            if (lower.EndsWith("_l") || lower.EndsWith("-l") || lower.EndsWith(" l")) side = "Left";
            else if (lower.EndsWith("_r") || lower.EndsWith("-r") || lower.EndsWith(" r")) side = "Right";
            if (side != null) s = s.Substring(0, s.Length - 2);
            var b = new StringBuilder(s.Length + 5);
            foreach (char c in s)
                if (c != '_' && c != '-' && c != ' ') b.Append(c);
            if (side != null) b.Append(side);
            return b.ToString();
        }
    }
}
