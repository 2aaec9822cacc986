//! facecast-protocol: motion frames and rig layouts, the OSC profiles facecast speaks
//! (FLAME, ARKit-52, VMC), and the recording formats (JSON, CSV). No ML and no audio here.
