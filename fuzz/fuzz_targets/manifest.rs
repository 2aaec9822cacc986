//! Arbitrary text into every model description reader: the model manifest
//! (`ModelManifest::read`), the holistic bundle (`Bundle::read`), the official `args.yml` import
//! (`parse_args_yml`, then the face or head configuration `convert` builds from it) and the
//! Wav2Vec2 `config.json`. Any panic is a bug; an error from a file reader must name the file;
//! whatever is accepted is written and read back accepted.
#![no_main]

use facecast_fuzz::{assert_names, Scratch};
use facecast_model::models::manifest::{
    face_config_from_args, head_config_from_args, parse_args_yml, ModelKind, ModelManifest,
};
use facecast_model::models::wav2vec2::Wav2Vec2Config;
use facecast_model::synth::Bundle;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let file = Scratch::new("manifest", "json", data);
    match ModelManifest::read(file.path()) {
        Ok(m) => {
            let _ = m.weights_path(file.path());
            let back = Scratch::new("manifest-back", "json", b"");
            m.write(back.path()).unwrap();
            let again = ModelManifest::read(back.path()).expect("a written manifest reads back");
            assert_eq!(again.kind, m.kind);
        }
        Err(e) => assert_names(&e, file.path()),
    }
    match Bundle::read(file.path()) {
        Ok(b) => {
            b.offline_sampling(0.0)
                .expect("offline_steps was checked on read");
            let back = Scratch::new("bundle-back", "json", b"");
            b.write(back.path()).unwrap();
            Bundle::read(back.path()).expect("a written bundle reads back");
        }
        Err(e) => assert_names(&e, file.path()),
    }
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(args) = parse_args_yml(text) {
        // What `convert` builds from it (the audio width comes from the checkpoint).
        let _ = match args.kind {
            ModelKind::Face => face_config_from_args(&args.model_params, 768).map(|_| ()),
            ModelKind::Head => head_config_from_args(&args.model_params).map(|_| ()),
        };
    }
    if let Ok(cfg) = Wav2Vec2Config::from_hf_json_str(text) {
        let _ = cfg.norm();
        assert!(cfg.total_stride() >= 1);
        let _ = cfg.receptive_field();
        let _ = cfg.num_frames(16_000);
    }
});
