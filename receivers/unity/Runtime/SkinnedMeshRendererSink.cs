using UnityEngine;

namespace Facecast.Receiver.Unity
{
    /// <summary>Lets the engine-independent BlendshapeMap write into a SkinnedMeshRenderer.</summary>
    sealed class SkinnedMeshRendererSink : IBlendshapeSink
    {
        readonly SkinnedMeshRenderer renderer;

        public SkinnedMeshRendererSink(SkinnedMeshRenderer renderer) { this.renderer = renderer; }

        public void SetBlendShapeWeight(int index, float weight) { renderer.SetBlendShapeWeight(index, weight); }
    }
}
