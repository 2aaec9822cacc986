using System;
using System.Collections.Generic;

namespace Facecast.Receiver
{
    /// <summary>The ARKit-52 blendshapes in facecast's canonical order (PROTOCOL §5).</summary>
    public static class ArkitNames
    {
        public const int Count = 52;

        static readonly string[] names =
        {
            "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
            "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
            "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight", "jawForward",
            "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft",
            "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
            "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
            "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft",
            "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
            "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
            "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
            "noseSneerRight", "tongueOut",
        };

        // camelCase (ARKit) and PascalCase (Perfect Sync) differ only in case.
        static readonly Dictionary<string, int> byName = Build();

        static Dictionary<string, int> Build()
        {
            var d = new Dictionary<string, int>(StringComparer.OrdinalIgnoreCase);
            for (int i = 0; i < names.Length; i++) d.Add(names[i], i);
            return d;
        }

        /// <summary>camelCase name of shape <paramref name="index"/>.</summary>
        public static string Name(int index) { return names[index]; }

        /// <summary>Perfect Sync (PascalCase) name of shape <paramref name="index"/>.</summary>
        public static string PerfectSyncName(int index)
        {
            string n = names[index];
            return char.ToUpperInvariant(n[0]) + n.Substring(1);
        }

        /// <summary>Index of an ARKit or Perfect Sync name, ignoring case; -1 if none.</summary>
        public static int IndexOf(string name)
        {
            int i;
            return name != null && byName.TryGetValue(name, out i) ? i : -1;
        }
    }
}
