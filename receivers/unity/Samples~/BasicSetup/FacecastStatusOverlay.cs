using Facecast.Receiver.Unity;
using UnityEngine;

/// <summary>Shows a FacecastReceiver's counters in the Game view: is anything arriving, and why not.</summary>
public sealed class FacecastStatusOverlay : MonoBehaviour
{
    public FacecastReceiver receiver;

    void OnGUI()
    {
        if (receiver == null || receiver.Stats == null) return;
        string text = receiver.Stats + "\nshown " + receiver.Playout.Shown + ", late " + receiver.Playout.Late +
            ", underruns " + receiver.Playout.Underruns;
        if (receiver.Stats.LastReject != null) text += "\nlast rejected: " + receiver.Stats.LastReject;
        GUI.Label(new Rect(10, 10, 900, 80), text);
    }
}
