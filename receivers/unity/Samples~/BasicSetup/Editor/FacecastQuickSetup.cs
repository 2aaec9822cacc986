using System.Collections.Generic;
using Facecast.Receiver;
using Facecast.Receiver.Unity;
using UnityEditor;
using UnityEngine;

/// <summary>
/// Tools ▸ Facecast ▸ Add Receiver to Selected Avatar: adds a FacecastReceiver to the selected
/// avatar and fills it in (renderers with ARKit blendshapes, humanoid Head/Neck bones), so
/// the sample needs no prefab or scene file.
/// </summary>
static class FacecastQuickSetup
{
    const string MenuPath = "Tools/Facecast/Add Receiver to Selected Avatar";

    [MenuItem(MenuPath)]
    static void AddToSelection()
    {
        GameObject avatar = Selection.activeGameObject;
        var receiver = avatar.GetComponent<FacecastReceiver>();
        if (receiver == null) receiver = Undo.AddComponent<FacecastReceiver>(avatar);
        Undo.RecordObject(receiver, "Set up facecast receiver");

        var report = new List<string>();
        var renderers = new List<SkinnedMeshRenderer>();
        foreach (SkinnedMeshRenderer smr in avatar.GetComponentsInChildren<SkinnedMeshRenderer>(true))
        {
            Mesh mesh = smr.sharedMesh;
            if (mesh == null || mesh.blendShapeCount == 0) continue;
            var names = new List<string>(mesh.blendShapeCount);
            for (int i = 0; i < mesh.blendShapeCount; i++) names.Add(mesh.GetBlendShapeName(i));
            var map = new BlendshapeMap(names);
            if (map.MatchedCount == 0) continue;
            renderers.Add(smr);
            report.Add(smr.name + ": " + map.MatchedCount + "/52 ARKit shapes");
        }
        receiver.renderers = renderers.ToArray();
        receiver.avatarRoot = avatar.transform;

        Animator animator = avatar.GetComponentInChildren<Animator>();
        if (animator != null && animator.isHuman)
        {
            receiver.headBone = animator.GetBoneTransform(HumanBodyBones.Head);
            receiver.neckBone = animator.GetBoneTransform(HumanBodyBones.Neck);
            report.Add("head " + Name(receiver.headBone) + ", neck " + Name(receiver.neckBone));
        }
        else report.Add("no humanoid Animator: assign Head Bone by hand");

        EditorUtility.SetDirty(receiver);
        if (renderers.Count == 0)
            report.Add("no mesh with ARKit blendshapes found: add Name Overrides for your shapes");
        Debug.Log("facecast: set up " + avatar.name + ": " + string.Join("; ", report.ToArray()), receiver);
    }

    [MenuItem(MenuPath, true)]
    static bool CanAdd() { return Selection.activeGameObject != null; }

    static string Name(Transform t) { return t != null ? t.name : "(none)"; }
}
