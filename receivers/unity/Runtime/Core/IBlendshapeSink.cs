namespace Facecast.Receiver
{
    /// <summary>Where weights go; SkinnedMeshRenderer has exactly this method.</summary>
    public interface IBlendshapeSink
    {
        void SetBlendShapeWeight(int index, float weight);
    }
}
