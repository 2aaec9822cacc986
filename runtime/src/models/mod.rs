//! Models, one to a file, each with a `Config` and a loader.
