// The slice of the UnityEngine/UnityEditor API that Runtime/*.cs and the sample use, with
// Unity's signatures, so test.sh can type-check that glue with mcs. It checks names and
// types against this file only; it is no substitute for compiling inside Unity.
using System;

namespace UnityEngine
{
    public class Object
    {
        public string name;
        public static implicit operator bool(Object o) { return !ReferenceEquals(o, null); }
    }

    public class Component : Object
    {
        public Transform transform;
        public GameObject gameObject;
        public T GetComponent<T>() where T : class { return null; }
        public T GetComponentInChildren<T>() where T : class { return null; }
        public T[] GetComponentsInChildren<T>(bool includeInactive) where T : class { return new T[0]; }
    }

    public class Behaviour : Component { public bool enabled; }
    public class MonoBehaviour : Behaviour { }
    public class Renderer : Component { }

    public class GameObject : Object
    {
        public Transform transform;
        public T GetComponent<T>() where T : class { return null; }
        public T GetComponentInChildren<T>() where T : class { return null; }
        public T[] GetComponentsInChildren<T>(bool includeInactive) where T : class { return new T[0]; }
    }

    public class Transform : Component
    {
        public Quaternion rotation;
        public Quaternion localRotation;
    }

    public struct Quaternion
    {
        public float x, y, z, w;
        public Quaternion(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
        public static Quaternion Inverse(Quaternion q) { return q; }
        public static Quaternion Slerp(Quaternion a, Quaternion b, float t) { return a; }
        public static Quaternion operator *(Quaternion a, Quaternion b) { return a; }
    }

    public struct Rect { public Rect(float x, float y, float w, float h) { } }

    public class Mesh : Object
    {
        public int blendShapeCount;
        public string GetBlendShapeName(int shapeIndex) { return ""; }
    }

    public class SkinnedMeshRenderer : Renderer
    {
        public Mesh sharedMesh;
        public void SetBlendShapeWeight(int index, float value) { }
    }

    public enum HumanBodyBones { Neck = 9, Head = 10 }

    public class Animator : Behaviour
    {
        public bool isHuman;
        public Transform GetBoneTransform(HumanBodyBones humanBoneId) { return null; }
    }

    public static class Debug
    {
        public static void Log(object message, Object context) { }
        public static void LogWarning(object message, Object context) { }
        public static void LogError(object message, Object context) { }
    }

    public static class Time { public static float unscaledTime; }
    public static class GUI { public static void Label(Rect position, string text) { } }

    public class PropertyAttribute : Attribute { }
    public sealed class HeaderAttribute : PropertyAttribute { public HeaderAttribute(string header) { } }
    public sealed class TooltipAttribute : PropertyAttribute { public TooltipAttribute(string tooltip) { } }
    public sealed class RangeAttribute : PropertyAttribute { public RangeAttribute(float min, float max) { } }
    public sealed class TextAreaAttribute : PropertyAttribute { public TextAreaAttribute(int minLines, int maxLines) { } }
    public sealed class SerializeField : Attribute { }
    public sealed class AddComponentMenu : Attribute { public AddComponentMenu(string menuName) { } }
    public sealed class DisallowMultipleComponent : Attribute { }
}

namespace UnityEditor
{
    public sealed class MenuItem : Attribute
    {
        public MenuItem(string itemName) { }
        public MenuItem(string itemName, bool isValidateFunction) { }
    }

    public static class Selection { public static UnityEngine.GameObject activeGameObject; }

    public static class Undo
    {
        public static T AddComponent<T>(UnityEngine.GameObject gameObject) where T : UnityEngine.Component { return null; }
        public static void RecordObject(UnityEngine.Object objectToUndo, string name) { }
    }

    public static class EditorUtility { public static void SetDirty(UnityEngine.Object target) { } }
}
