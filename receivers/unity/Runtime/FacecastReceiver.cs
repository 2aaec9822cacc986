using System.Collections.Generic;
using System.Net.Sockets;
using UnityEngine;

namespace Facecast.Receiver.Unity
{
    /// <summary>
    /// Receives a facecast stream (arkit, flame or vmc profile) and drives blendshapes and the
    /// head. All protocol work is in the engine-independent core (Runtime/Core, tested with
    /// mono); this component only wires it to Unity objects.
    /// </summary>
    [AddComponentMenu("Facecast/Facecast Receiver")]
    [DisallowMultipleComponent]
    public sealed class FacecastReceiver : MonoBehaviour
    {
        [Header("Network")]
        [Tooltip("UDP port facecast sends to: facecast stream … --to PROFILE@<this machine's IP>:PORT")]
        public int port = 9000;

        [Tooltip("0.0.0.0 listens on every interface (a sender on the LAN); 127.0.0.1 only this machine")]
        public string bindAddress = "0.0.0.0";

        [Tooltip("The PROFILE of facecast's --to: arkit, flame or vmc")]
        public FacecastProfile profile = FacecastProfile.Arkit;

        [Tooltip("facecast's --character (namespace /facecast/<character>); not used by vmc")]
        public string character = "default";

        [Header("Playout")]
        [Tooltip("Frames (1/30 s each) behind the earliest arrival: absorbs network jitter. 2–3 is typical; 0 shows each frame as soon as it is due")]
        [Range(0f, 10f)]
        public float delayFrames = 2f;

        [Tooltip("Blend between the two frames around the play time (smooth at any game frame rate) or hold whole frames")]
        public bool interpolate = true;

        [Header("Face")]
        [Tooltip("Meshes with ARKit / Perfect Sync blendshapes (face, teeth, tongue, …)")]
        public SkinnedMeshRenderer[] renderers = new SkinnedMeshRenderer[0];

        [Tooltip("facecast's weights are 0–1; SetBlendShapeWeight takes 0–100")]
        public float weightScale = BlendshapeMap.UnityWeightScale;

        [Tooltip("ARKit shapes whose blendshape has another name on your mesh")]
        public List<BlendshapeOverride> nameOverrides = new List<BlendshapeOverride>();

        [Header("Head")]
        [Tooltip("Gets the head-on-neck rotation: FLAME neck / VMC Head (humanoid Head bone)")]
        public Transform headBone;

        [Tooltip("Optional: gets the root rotation: FLAME global / VMC Neck (humanoid Neck bone)")]
        public Transform neckBone;

        [Tooltip("The avatar root, facing +Z; rotations are in its axes. Empty: this object")]
        public Transform avatarRoot;

        [Tooltip("0 keeps the rest pose, 1 applies facecast's rotation fully")]
        [Range(0f, 1f)]
        public float headWeight = 1f;

        [Header("Status")]
#pragma warning disable 0414 // written for the inspector, never read by code
        [SerializeField, TextArea(2, 4)] string status = "";
#pragma warning restore 0414

        FacecastStreamPlayer player;
        BlendshapeMap[] maps;
        SkinnedMeshRendererSink[] sinks;
        BoneRetarget headRetarget, neckRetarget;
        Quaternion headRest, neckRest;
        float nextStatus;

        /// <summary>Counters of the network side (frames, rejected with reasons, streams).</summary>
        public ReceiverStats Stats { get { return player != null ? player.Receiver.Stats : null; } }

        /// <summary>The jitter buffer (shown, late, underruns).</summary>
        public PlayoutBuffer Playout { get { return player != null ? player.Playout : null; } }

        /// <summary>The frame applied last, or null before the first.</summary>
        public FaceFrame CurrentFrame { get { return player != null && player.HasFrame ? player.Current : null; } }

        void OnEnable()
        {
            BuildMaps();
            Transform root = avatarRoot != null ? avatarRoot : transform;
            if (headBone != null) headRetarget = Capture(headBone, root, out headRest);
            if (neckBone != null) neckRetarget = Capture(neckBone, root, out neckRest);

            var options = new ReceiverOptions { Port = port, BindAddress = bindAddress, Profile = profile, Character = character };
            player = new FacecastStreamPlayer(options, delayFrames / 30.0, interpolate);
            try
            {
                player.Start();
            }
            catch (SocketException e)
            {
                Debug.LogError("facecast: cannot listen on " + bindAddress + ":" + port + " (" + e.SocketErrorCode + ")", this);
                player = null;
                enabled = false;
                return;
            }
            Debug.Log("facecast: listening for " + profile + " on " + bindAddress + ":" + port, this);
        }

        void OnDisable()
        {
            if (player != null)
            {
                player.Dispose();   // stops and joins the receive thread, closes the socket
                player = null;
            }
            // Leave the avatar as it was found.
            if (headBone != null) headBone.localRotation = headRest;
            if (neckBone != null) neckBone.localRotation = neckRest;
        }

        void OnValidate()
        {
            if (player == null) return;
            player.Playout.Delay = delayFrames / 30.0;
            player.Playout.Interpolate = interpolate;
        }

        // LateUpdate, not Update: it runs after the Animator, so an idle animation on the same
        // bones and blendshapes does not overwrite the face.
        void LateUpdate()
        {
            if (player == null) return;
            if (player.Update())
            {
                FaceFrame f = player.Current;
                for (int i = 0; i < maps.Length; i++)
                    if (maps[i] != null) maps[i].Apply(f, sinks[i], weightScale);
                Quat q;
                if (neckBone != null && HeadPose.TryGetNeck(f, out q)) Pose(neckBone, neckRetarget, neckRest, q);
                if (headBone != null && HeadPose.TryGetHead(f, out q)) Pose(headBone, headRetarget, headRest, q);
            }
            if (Time.unscaledTime >= nextStatus)
            {
                nextStatus = Time.unscaledTime + 0.5f;
                status = player.Receiver.Stats + "\nshown " + player.Playout.Shown + ", late " + player.Playout.Late +
                    ", underruns " + player.Playout.Underruns + "\n" + (player.Receiver.Stats.LastReject ?? "");
            }
        }

        void Pose(Transform bone, BoneRetarget retarget, Quaternion rest, Quat q)
        {
            Quaternion target = UnityMath.ToUnity(retarget.LocalRotation(q));
            bone.localRotation = headWeight >= 1f ? target : Quaternion.Slerp(rest, target, headWeight);
        }

        static BoneRetarget Capture(Transform bone, Transform root, out Quaternion rest)
        {
            rest = bone.localRotation;
            Quaternion inAvatar = Quaternion.Inverse(root.rotation) * bone.rotation;
            return new BoneRetarget(UnityMath.ToCore(bone.localRotation), UnityMath.ToCore(inAvatar));
        }

        void BuildMaps()
        {
            var overrides = new Dictionary<string, string>();
            foreach (BlendshapeOverride o in nameOverrides)
                if (o != null && !string.IsNullOrEmpty(o.arkitName)) overrides[o.arkitName] = o.blendshapeName ?? "";
            maps = new BlendshapeMap[renderers.Length];
            sinks = new SkinnedMeshRendererSink[renderers.Length];
            for (int r = 0; r < renderers.Length; r++)
            {
                SkinnedMeshRenderer smr = renderers[r];
                if (smr == null || smr.sharedMesh == null) continue;
                Mesh mesh = smr.sharedMesh;
                var names = new List<string>(mesh.blendShapeCount);
                for (int i = 0; i < mesh.blendShapeCount; i++) names.Add(mesh.GetBlendShapeName(i));
                maps[r] = new BlendshapeMap(names, overrides);
                sinks[r] = new SkinnedMeshRendererSink(smr);
                foreach (string w in maps[r].Warnings) Debug.LogWarning("facecast: " + smr.name + ": " + w, this);
                Debug.Log("facecast: " + smr.name + ": " + maps[r].MatchedCount + " of 52 ARKit shapes mapped" +
                    (maps[r].MatchedCount < 52 ? " (missing: " + string.Join(", ", maps[r].Unmatched) + ")" : ""), this);
            }
        }
    }
}
