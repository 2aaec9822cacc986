using System;
using UnityEngine;

namespace Facecast.Receiver.Unity
{
    /// <summary>One inspector row: drive this mesh blendshape from that ARKit shape.</summary>
    [Serializable]
    public sealed class BlendshapeOverride
    {
        [Tooltip("ARKit name, any case: jawOpen, JawOpen, eyeBlinkLeft, …")]
        public string arkitName;

        [Tooltip("The mesh's blendshape name, exactly; empty leaves the ARKit shape unused")]
        public string blendshapeName;
    }
}
