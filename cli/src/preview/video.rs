//! Where `facecast preview`'s frames go: an MP4 encoded by `ffmpeg` (raw RGB frames on its
//! standard input, the audio as a second input), or numbered PNG files in a folder. Neither is
//! left looking complete when it is not: the MP4 is written to a temporary file renamed onto
//! the target when ffmpeg succeeds, the frames to a temporary folder renamed onto the target
//! folder when the last one is written.

use std::collections::VecDeque;
use std::ffi::OsString;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::thread::JoinHandle;

use anyhow::{bail, Context, Result};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ColorType, ImageEncoder};

use crate::output::AtomicFile;

/// `ffmpeg` on `PATH`, if any.
pub fn find_ffmpeg() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("ffmpeg"))
        .find(|p| is_executable(p))
}

fn is_executable(p: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    }
    #[cfg(not(unix))]
    {
        p.is_file()
    }
}

/// How many bytes of ffmpeg's standard error are kept for an error message.
const STDERR_TAIL: usize = 4096;

/// An ffmpeg process encoding frames into an MP4 (H.264 yuv420p, AAC audio).
pub struct Encoder {
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<JoinHandle<Vec<u8>>>,
    /// Committed when ffmpeg succeeds.
    out: Option<AtomicFile>,
    frame_bytes: usize,
}

impl Encoder {
    /// Starts `ffmpeg` writing `out`'s temporary file: `width`×`height` RGB frames at `fps`,
    /// and `audio` from its start (ffmpeg decodes it) if given.
    pub fn start(
        ffmpeg: &Path,
        out: AtomicFile,
        width: u32,
        height: u32,
        fps: f64,
        audio: Option<&Path>,
    ) -> Result<Encoder> {
        let words = |w: &[&str]| w.iter().map(OsString::from).collect::<Vec<_>>();
        let mut args = words(&["-hide_banner", "-nostats", "-loglevel", "error", "-y"]);
        args.extend(words(&["-f", "rawvideo", "-pix_fmt", "rgb24"]));
        args.extend(words(&["-video_size", &format!("{width}x{height}")]));
        args.extend(words(&["-framerate", &format!("{fps}"), "-i", "pipe:0"]));
        if let Some(a) = audio {
            args.push("-i".into());
            args.push(a.as_os_str().to_owned());
        }
        args.extend(words(&["-map", "0:v:0"]));
        if audio.is_some() {
            args.extend(words(&["-map", "1:a:0", "-c:a", "aac", "-b:a", "160k"]));
        }
        args.extend(words(&[
            "-c:v", "libx264", "-preset", "veryfast", "-crf", "18",
        ]));
        args.extend(words(&[
            "-pix_fmt",
            "yuv420p",
            "-movflags",
            "+faststart",
            "-f",
            "mp4",
        ]));
        args.push(out.temp_path().as_os_str().to_owned());
        let mut child = Command::new(ffmpeg)
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", ffmpeg.display()))?;
        let stdin = child.stdin.take();
        let mut err = child.stderr.take().expect("piped standard error");
        // Drained as it comes, so ffmpeg never blocks on a full pipe; the tail is kept.
        let stderr = std::thread::spawn(move || {
            let mut tail = VecDeque::with_capacity(STDERR_TAIL);
            let mut buf = [0u8; 4096];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                for &b in &buf[..n] {
                    if tail.len() == STDERR_TAIL {
                        tail.pop_front();
                    }
                    tail.push_back(b);
                }
            }
            tail.into_iter().collect()
        });
        Ok(Encoder {
            child,
            stdin,
            stderr: Some(stderr),
            out: Some(out),
            frame_bytes: width as usize * height as usize * 3,
        })
    }

    /// Sends one RGB frame. If ffmpeg has stopped, the error is its own (exit status and the
    /// end of what it printed).
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        debug_assert_eq!(rgb.len(), self.frame_bytes);
        let stdin = self.stdin.as_mut().expect("open until finished");
        if let Err(e) = stdin.write_all(rgb) {
            self.stdin = None;
            return Err(self.failure(Some(e)));
        }
        Ok(())
    }

    /// Closes ffmpeg's input, waits for it and, when it succeeded, renames the MP4 onto the
    /// target.
    pub fn finish(mut self) -> Result<()> {
        self.stdin = None;
        let status = self.child.wait().context("waiting for ffmpeg")?;
        let tail = self.stderr_tail();
        if !status.success() {
            bail!("ffmpeg failed ({status}){}", shown(&tail));
        }
        let out = self.out.take().expect("open until finished");
        let path = out.path().to_path_buf();
        out.commit()
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    /// ffmpeg's failure after writing to it failed with `e`.
    fn failure(&mut self, e: Option<std::io::Error>) -> anyhow::Error {
        let status = self.child.wait();
        let tail = self.stderr_tail();
        match status {
            Ok(s) if !s.success() => anyhow::anyhow!("ffmpeg failed ({s}){}", shown(&tail)),
            _ => anyhow::anyhow!(
                "ffmpeg stopped reading frames{}{}",
                e.map(|e| format!(": {e}")).unwrap_or_default(),
                shown(&tail)
            ),
        }
    }

    fn stderr_tail(&mut self) -> String {
        let bytes = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        String::from_utf8_lossy(&bytes).trim().to_string()
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        // Not finished (an error while drawing): stop ffmpeg; the AtomicFile removes its file.
        if self.stdin.take().is_some() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// `tail` as the end of an error message: its last 15 lines, indented.
fn shown(tail: &str) -> String {
    if tail.is_empty() {
        return String::new();
    }
    let lines: Vec<&str> = tail.lines().collect();
    let from = lines.len().saturating_sub(15);
    format!("; it said:\n  {}", lines[from..].join("\n  "))
}

/// The name of frame `index` (from 0) in a folder of `count` frames: `frame_00000.png`.
pub fn frame_name(index: usize, count: usize) -> String {
    let digits = digits(count);
    format!("frame_{index:0digits$}.png")
}

fn digits(count: usize) -> usize {
    count.saturating_sub(1).to_string().len().max(5)
}

/// The printf pattern of [`frame_name`] (for ffmpeg's image reader).
pub fn frame_pattern(count: usize) -> String {
    format!("frame_%0{}d.png", digits(count))
}

/// Numbered PNG frames written into a temporary folder next to the target, renamed onto it
/// when all are written.
pub struct FrameDir {
    target: PathBuf,
    temp: Option<PathBuf>,
    count: usize,
    written: usize,
}

impl FrameDir {
    /// Checks `target` (a folder that does not exist, is empty, or holds only frames of an
    /// earlier preview, which are replaced) and creates the temporary folder for `count`
    /// frames. Errors name `option` and the folder.
    pub fn create(option: &str, target: &Path, count: usize) -> Result<FrameDir> {
        let shown = target.display();
        let fail = |why: String| anyhow::anyhow!("{option} {shown}: {why}");
        let name = target
            .file_name()
            .ok_or_else(|| fail("does not name a folder".into()))?
            .to_string_lossy()
            .into_owned();
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !parent.is_dir() {
            return Err(fail(format!(
                "the folder {} does not exist",
                parent.display()
            )));
        }
        match std::fs::metadata(target) {
            Ok(m) if !m.is_dir() => {
                return Err(fail("is a file; name a folder for the frames".into()))
            }
            Ok(_) => {
                let entries = std::fs::read_dir(target).map_err(|e| fail(e.to_string()))?;
                for e in entries {
                    let e = e.map_err(|e| fail(e.to_string()))?;
                    let n = e.file_name().to_string_lossy().into_owned();
                    if !is_frame_name(&n) {
                        return Err(fail(format!(
                            "the folder holds {n}, which is not a preview frame; \
                             name a new or empty folder"
                        )));
                    }
                }
            }
            Err(_) => {}
        }
        let temp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&temp);
        std::fs::create_dir(&temp).map_err(|e| {
            fail(format!(
                "cannot create a folder in {}: {e}",
                parent.display()
            ))
        })?;
        Ok(FrameDir {
            target: target.to_path_buf(),
            temp: Some(temp),
            count,
            written: 0,
        })
    }

    /// Writes the next frame (`width`×`height` RGB) as PNG.
    pub fn push(&mut self, rgb: &[u8], width: u32, height: u32) -> Result<()> {
        let temp = self.temp.as_ref().expect("open until finished");
        let path = temp.join(frame_name(self.written, self.count));
        let write = || -> Result<()> {
            let mut f = std::io::BufWriter::new(std::fs::File::create(&path)?);
            PngEncoder::new_with_quality(&mut f, CompressionType::Fast, FilterType::Sub)
                .write_image(rgb, width, height, ColorType::Rgb8)?;
            f.flush()?;
            Ok(())
        };
        write().with_context(|| {
            format!(
                "writing {} (frame {} of {})",
                self.target
                    .join(frame_name(self.written, self.count))
                    .display(),
                self.written,
                self.count
            )
        })?;
        self.written += 1;
        Ok(())
    }

    /// Renames the finished folder onto the target (replacing an earlier preview's frames).
    pub fn finish(mut self) -> Result<()> {
        let temp = self.temp.take().expect("open until finished");
        let fail = |e: std::io::Error| {
            let _ = std::fs::remove_dir_all(&temp);
            anyhow::anyhow!(
                "{}: cannot put the frames there: {e}",
                self.target.display()
            )
        };
        if self.target.is_dir() {
            let old = temp.with_extension("old");
            std::fs::rename(&self.target, &old).map_err(fail)?;
            if let Err(e) = std::fs::rename(&temp, &self.target) {
                let _ = std::fs::rename(&old, &self.target);
                return Err(fail(e));
            }
            let _ = std::fs::remove_dir_all(&old);
        } else {
            std::fs::rename(&temp, &self.target).map_err(fail)?;
        }
        Ok(())
    }
}

impl Drop for FrameDir {
    fn drop(&mut self) {
        if let Some(t) = self.temp.take() {
            let _ = std::fs::remove_dir_all(t);
        }
    }
}

/// `frame_` + digits + `.png`.
fn is_frame_name(n: &str) -> bool {
    n.strip_prefix("frame_")
        .and_then(|r| r.strip_suffix(".png"))
        .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
}

/// The ffmpeg command that makes `out` from the frames in `dir` (and `audio`).
pub fn mux_command(dir: &Path, count: usize, fps: f64, audio: Option<&Path>, out: &Path) -> String {
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let audio = audio
        .map(|a| format!(" -i {} -c:a aac", q(a)))
        .unwrap_or_default();
    format!(
        "ffmpeg -framerate {fps} -i {}{audio} -c:v libx264 -pix_fmt yuv420p {}",
        q(&dir.join(frame_pattern(count))),
        q(out)
    )
}

fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-%+:,=".contains(&b))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_names_sort_and_match_their_pattern() {
        assert_eq!(frame_name(7, 371), "frame_00007.png");
        assert_eq!(frame_pattern(371), "frame_%05d.png");
        assert_eq!(frame_name(7, 200_001), "frame_000007.png");
        assert!(is_frame_name("frame_00007.png"));
        assert!(!is_frame_name("frame_.png"));
        assert!(!is_frame_name("notes.txt"));
        assert_eq!(shell_quote("a b'c"), r"'a b'\''c'");
    }
}
