//! `cargo xtask bundle facecast-plugin --release`: builds the plugin and lays out
//! `target/bundled/facecast.clap` and `target/bundled/facecast.vst3` with nice-plug's bundler
//! (names from `bundler.toml`). Other `cargo build` flags pass through.
//!
//! On Linux a `--release` bundle's libraries are then stripped (90 MB → 18 MB: the release
//! profile keeps line tables for the tests' backtraces) with binutils' `objcopy`; the debug info
//! goes to `target/bundled/debug/<library>.debug`, linked from the library by `.gnu_debuglink`,
//! so a debugger or a crash report can still find it.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

pub fn run(args: &[String]) -> Result<()> {
    let all = std::iter::once("bundle".to_string()).chain(args.iter().cloned());
    nice_plug_xtask::main_with_args("cargo xtask", all)?;
    if cfg!(target_os = "linux") && args.iter().any(|a| a == "--release") {
        // nice-plug's bundler has moved to the workspace root.
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("target"));
        let bundled = target.join("bundled");
        for lib in linux_libraries(&bundled)? {
            let debug = strip(&lib, &bundled.join("debug"))?;
            println!(
                "stripped {} ({:.1} MB; debug info in {})",
                lib.display(),
                std::fs::metadata(&lib)?.len() as f64 / 1e6,
                debug.display()
            );
        }
    }
    Ok(())
}

/// The plugin libraries in a bundle folder: `*.clap` files and `*.vst3/Contents/x86_64-linux/*.so`.
fn linux_libraries(bundled: &Path) -> Result<Vec<PathBuf>> {
    let mut libs = Vec::new();
    let entries =
        std::fs::read_dir(bundled).with_context(|| format!("reading {}", bundled.display()))?;
    for e in entries {
        let p = e?.path();
        match p.extension().and_then(|x| x.to_str()) {
            Some("clap") if p.is_file() => libs.push(p),
            Some("vst3") => {
                let arch = p.join("Contents/x86_64-linux");
                if let Ok(inner) = std::fs::read_dir(&arch) {
                    for f in inner {
                        let f = f?.path();
                        if f.extension().is_some_and(|x| x == "so") {
                            libs.push(f);
                        }
                    }
                }
            }
            _ => {}
        }
    }
    libs.sort();
    Ok(libs)
}

/// Moves `lib`'s debug info to `debug_dir/<file name>.debug`, strips what the dynamic loader does
/// not need, and links the two; returns the debug file.
pub fn strip(lib: &Path, debug_dir: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(debug_dir)
        .with_context(|| format!("creating {}", debug_dir.display()))?;
    let name = lib.file_name().context("a library path has a file name")?;
    let mut debug_name = name.to_os_string();
    debug_name.push(".debug");
    let debug = debug_dir.join(debug_name);
    objcopy(&[
        "--only-keep-debug".as_ref(),
        lib.as_os_str(),
        debug.as_os_str(),
    ])?;
    let link = format!("--add-gnu-debuglink={}", debug.display());
    objcopy(&["--strip-unneeded".as_ref(), link.as_ref(), lib.as_os_str()])?;
    Ok(debug)
}

fn objcopy(args: &[&std::ffi::OsStr]) -> Result<()> {
    let out = Command::new("objcopy")
        .args(args)
        .output()
        .context("running objcopy (binutils) to strip the bundle")?;
    if !out.status.success() {
        bail!(
            "objcopy {:?} failed: {}",
            args,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    /// A library built with line tables (this test's own executable is one such ELF file):
    /// smaller after, the debug file holds the line tables, and the library names it.
    #[test]
    fn strip_keeps_the_debug_info_beside_the_library() {
        let dir = std::env::temp_dir().join(format!("facecast-strip-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lib = dir.join("facecast.clap");
        std::fs::copy(std::env::current_exe().unwrap(), &lib).unwrap();
        let before = std::fs::metadata(&lib).unwrap().len();
        let debug = strip(&lib, &dir.join("debug")).unwrap();
        let after = std::fs::metadata(&lib).unwrap().len();
        assert!(after * 2 < before, "{before} → {after} bytes");
        let sections = |p: &Path| {
            let o = Command::new("objdump").arg("-h").arg(p).output().unwrap();
            String::from_utf8_lossy(&o.stdout).into_owned()
        };
        let (l, d) = (sections(&lib), sections(&debug));
        assert!(!l.contains(".debug_line"), "{l}");
        assert!(l.contains(".gnu_debuglink"), "{l}");
        assert!(d.contains(".debug_line"), "{d}");
        assert_eq!(debug, dir.join("debug/facecast.clap.debug"));
        assert_eq!(linux_libraries(&dir).unwrap(), [lib]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
