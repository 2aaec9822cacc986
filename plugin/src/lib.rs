//! The facecast CLAP/VST3 plugin: a thin shell around the runtime engine.
//! Nothing is exported yet; the plugin is not part of this release (README, "Status").
