using System;
using System.Collections.Generic;
using System.IO;

namespace Facecast.Receiver.Tests
{
    /// <summary>A facecast JSON recording (PROTOCOL §8), split into its layout's groups.</summary>
    public sealed class Recording
    {
        public sealed class Frame
        {
            public int Index;
            public double Time;
            public float[] Arkit;                 // null if the layout has no arkit group
            public float[] Neck, Global, Jaw;     // FLAME axis-angle, or null
        }

        public readonly List<Frame> Frames = new List<Frame>();

        public static Recording Load(string path)
        {
            var root = (Dictionary<string, object>)MiniJson.Parse(File.ReadAllText(path));
            var groups = (List<object>)((Dictionary<string, object>)root["layout"])["groups"];
            var kinds = new List<string>();
            var sizes = new List<int>();
            foreach (Dictionary<string, object> g in groups)
            {
                string kind = (string)g["kind"];
                kinds.Add(kind);
                switch (kind)
                {
                    case "arkit": sizes.Add(52); break;
                    case "global": case "neck": case "jaw": sizes.Add(3); break;
                    case "eyes": sizes.Add(6); break;
                    case "expression": sizes.Add(((MiniJson.Number)g["count"]).Int); break;
                    case "vertices": sizes.Add(3 * ((MiniJson.Number)g["count"]).Int); break;
                    default: throw new FormatException("unknown group " + kind);
                }
            }
            var rec = new Recording();
            foreach (Dictionary<string, object> f in (List<object>)root["frames"])
            {
                var values = (List<object>)f["values"];
                var fr = new Frame
                {
                    Index = ((MiniJson.Number)f["index"]).Int,
                    Time = ((MiniJson.Number)f["time"]).Double,
                };
                int at = 0;
                for (int g = 0; g < kinds.Count; g++)
                {
                    var v = new float[sizes[g]];
                    for (int k = 0; k < v.Length; k++) v[k] = ((MiniJson.Number)values[at + k]).Float;
                    at += v.Length;
                    switch (kinds[g])
                    {
                        case "arkit": fr.Arkit = v; break;
                        case "neck": fr.Neck = v; break;
                        case "global": fr.Global = v; break;
                        case "jaw": fr.Jaw = v; break;
                    }
                }
                if (at != values.Count) throw new FormatException("frame " + fr.Index + ": " + values.Count + " values, layout has " + at);
                rec.Frames.Add(fr);
            }
            return rec;
        }
    }
}
