//! Content digests: what names a model or an audio file by its bytes (batch skip keys, the
//! model a recording was made with).

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sha2::{Digest, Sha256};

/// SHA-256 over every file a bundle reads: the bundle itself, the face and head manifests and
/// their weights, the audio encoder's configuration and the template. Each file's digest is
/// hashed with its role, so moving files changes nothing and changing any byte changes it.
pub fn model_digest(bundle_path: &Path) -> Result<String> {
    let b = facecast_model::synth::Bundle::read(bundle_path)?;
    let mut files: Vec<(&str, PathBuf)> = vec![("bundle", bundle_path.to_path_buf())];
    let mut manifest = |role: &'static str, weights: &'static str, p: &Path| -> Result<()> {
        let m = facecast_model::synth::Bundle::resolve(bundle_path, p);
        let w = facecast_model::models::manifest::ModelManifest::read(&m)?.weights_path(&m);
        files.push((role, m));
        files.push((weights, w));
        Ok(())
    };
    manifest("face", "face_weights", &b.face)?;
    if let Some(h) = &b.head {
        manifest("head", "head_weights", h)?;
    }
    files.push((
        "audio_encoder",
        facecast_model::synth::Bundle::resolve(bundle_path, &b.audio_encoder),
    ));
    if let Some(t) = &b.face_template {
        files.push((
            "face_template",
            facecast_model::synth::Bundle::resolve(bundle_path, t),
        ));
    }
    let mut all = Sha256::new();
    for (role, p) in files {
        let d = file_sha256(&p).with_context(|| format!("reading {}", p.display()))?;
        all.update(format!("{role} {d}\n").as_bytes());
    }
    Ok(hex(&all.finalize()))
}

/// SHA-256 of `data`, as 64 lowercase hex digits.
pub fn sha256_hex(data: &[u8]) -> String {
    hex(&Sha256::digest(data))
}

/// SHA-256 of a file's bytes, hex, read in blocks (a long recording is not held whole).
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match f.read(&mut buf) {
            Ok(0) => return Ok(hex(&h.finalize())),
            Ok(n) => h.update(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

/// Lowercase hex digits of `bytes` (sha2's digests have no `LowerHex`).
fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(2 * bytes.len());
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digests_are_lowercase_hex() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let p = std::env::temp_dir().join(format!("facecast-sha-{}.bin", std::process::id()));
        // Over one read block (64 KiB), in uneven pieces.
        std::fs::write(&p, vec![b'a'; 1_000_000]).unwrap();
        let d = file_sha256(&p);
        let _ = std::fs::remove_file(&p);
        assert_eq!(
            d.unwrap(),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
        );
    }
}
