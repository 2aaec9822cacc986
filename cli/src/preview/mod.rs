//! `facecast preview`: a drawn face animated from a recording, with its audio, as an MP4 (or
//! PNG frames), to judge lip sync by eye.
//!
//! Video frame `n` shows the face at time `n / fps` (the recording's fps): the last recording
//! frame whose time rounds to that frame or earlier, so a recording that starts after 0 s holds
//! its first frame until then and the audio (which starts at 0 s, as recording time does) stays
//! in sync.

mod face;
mod video;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_protocol::{GroupKind, Recording};
use tiny_skia::Pixmap;

use crate::output;

#[derive(Args, Debug)]
pub struct PreviewArgs {
    /// Animation (facecast recording JSON or CSV) with an `arkit` group; `jaw`, `neck` and
    /// `global` are used when present.
    pub animation: PathBuf,
    /// The speech the animation was made from (any format ffmpeg reads): its start is the
    /// animation's time 0. Without it the video is silent; with frames, the printed ffmpeg
    /// command adds it.
    #[arg(long)]
    pub audio: Option<PathBuf>,
    /// Output video: MP4 (H.264 + AAC, at the animation's frame rate, through `ffmpeg` on
    /// PATH). A folder (ending in `/`, or one that exists) gets PNG frames instead; so does
    /// `<OUT without extension>-frames/` when ffmpeg is not found.
    #[arg(long, short, required_unless_present = "frames")]
    pub out: Option<PathBuf>,
    /// Write numbered PNG frames (frame_00000.png, ...) into this folder instead of a video; a
    /// folder that holds an earlier preview's frames is replaced.
    #[arg(long, conflicts_with = "out", value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// Width and height of the picture in pixels (even, 64 to 4096).
    #[arg(long, default_value_t = 512)]
    pub size: u32,
}

/// Where the frames go.
enum Target {
    Video { path: PathBuf, ffmpeg: PathBuf },
    Frames { dir: PathBuf, option: &'static str },
}

pub fn run(a: PreviewArgs) -> Result<()> {
    let size = a.size;
    if !(64..=4096).contains(&size) || !size.is_multiple_of(2) {
        bail!("--size {size}: expected an even number of pixels, 64 to 4096");
    }
    if let Some(audio) = &a.audio {
        match std::fs::metadata(audio) {
            Ok(m) if m.is_file() => {}
            Ok(_) => bail!("--audio {}: is not a file", audio.display()),
            Err(e) => bail!("--audio {}: {}", audio.display(), io_reason(&e)),
        }
    }
    let (target, fallback) = target(&a)?;
    let rec = Recording::load(&a.animation)
        .with_context(|| format!("reading {}", a.animation.display()))?;
    if !rec.layout().contains(GroupKind::Arkit) {
        let groups: Vec<&str> = rec
            .layout()
            .groups()
            .iter()
            .map(|g| g.kind().name())
            .collect();
        bail!(
            "{} has no `arkit` group (its groups: {}): the preview draws the face from ARKit \
             blendshapes; render with an ARKit model (the default model's layout is jaw, \
             arkit, neck), or retarget the animation to ARKit first (`facecast retarget apply \
             --map`)",
            a.animation.display(),
            groups.join(", ")
        );
    }
    if rec.frames().is_empty() {
        bail!(
            "{} has no frames; nothing to preview",
            a.animation.display()
        );
    }
    let fps = rec.header().fps;
    let times: Vec<f64> = rec.frames().iter().map(|f| f.time()).collect();
    let plan = schedule(&times, fps).with_context(|| a.animation.display().to_string())?;
    let poses: Vec<face::Pose> = rec
        .frames()
        .iter()
        .map(|f| face::Pose::from_frame(f).expect("the layout has an arkit group"))
        .collect();

    let start = Instant::now();
    let mut pixmap = Pixmap::new(size, size).context("allocating the picture")?;
    let mut rgb = vec![0u8; size as usize * size as usize * 3];
    let mut draw = |i: usize, rgb: &mut Vec<u8>| {
        face::draw(&poses[i], &mut pixmap);
        // Everything drawn is opaque, so premultiplied RGBA is plain RGBA.
        for (d, s) in rgb.chunks_exact_mut(3).zip(pixmap.data().chunks_exact(4)) {
            d.copy_from_slice(&s[..3]);
        }
    };
    let count = plan.len();
    let seconds = count as f64 / fps;
    match &target {
        Target::Video { path, ffmpeg } => {
            let inputs: Vec<(&str, &Path)> =
                std::iter::once(("the animation", a.animation.as_path()))
                    .chain(a.audio.as_deref().map(|p| ("--audio", p)))
                    .collect();
            let out = output::create_all(&[("-o", path)], &inputs)?
                .pop()
                .context("the output file")?;
            let mut enc = video::Encoder::start(ffmpeg, out, size, size, fps, a.audio.as_deref())?;
            for &i in &plan {
                draw(i, &mut rgb);
                enc.push(&rgb)
                    .with_context(|| format!("encoding {}", path.display()))?;
            }
            enc.finish()
                .with_context(|| format!("encoding {}", path.display()))?;
            println!(
                "wrote {} ({count} frames at {fps} fps, {seconds:.2} s, {size}x{size}, {}) in {:.1} s",
                path.display(),
                a.audio
                    .as_ref()
                    .map_or("silent".to_string(), |p| format!("audio {}", p.display())),
                start.elapsed().as_secs_f64()
            );
        }
        Target::Frames { dir, option } => {
            let mut frames = video::FrameDir::create(option, dir, count)?;
            for &i in &plan {
                draw(i, &mut rgb);
                frames.push(&rgb, size, size)?;
            }
            frames.finish()?;
            println!(
                "wrote {count} frames ({}) to {} ({fps} fps, {seconds:.2} s, {size}x{size}) in {:.1} s",
                video::frame_pattern(count),
                dir.display(),
                start.elapsed().as_secs_f64()
            );
            let video = fallback
                .clone()
                .unwrap_or_else(|| dir.with_extension("mp4"));
            if fallback.is_some() {
                eprintln!(
                    "ffmpeg was not found on PATH, so {} has PNG frames instead of {}: install \
                     ffmpeg (Debian/Ubuntu: apt-get install ffmpeg) and run this again, or mux them:",
                    dir.display(),
                    video.display()
                );
            } else {
                eprintln!("to make a video of them:");
            }
            eprintln!(
                "  {}",
                video::mux_command(dir, count, fps, a.audio.as_deref(), &video)
            );
        }
    }
    let held = plan.iter().take_while(|&&i| i == 0).count();
    if held > 1 {
        eprintln!(
            "note: the animation starts at {:.3} s; its first frame is shown from 0 s ({} frames)",
            times[0],
            held - 1
        );
    }
    Ok(())
}

/// Where the frames go and, when ffmpeg was wanted but is missing, the video that was asked
/// for.
fn target(a: &PreviewArgs) -> Result<(Target, Option<PathBuf>)> {
    if let Some(dir) = &a.frames {
        return Ok((
            Target::Frames {
                dir: dir.clone(),
                option: "--frames",
            },
            None,
        ));
    }
    let out = a.out.clone().context("-o or --frames is needed")?;
    if out.as_os_str().to_string_lossy().ends_with('/') || out.is_dir() {
        return Ok((
            Target::Frames {
                dir: out,
                option: "-o",
            },
            None,
        ));
    }
    match video::find_ffmpeg() {
        Some(ffmpeg) => Ok((Target::Video { path: out, ffmpeg }, None)),
        None => {
            let stem = out
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "preview".into());
            let dir = out.with_file_name(format!("{stem}-frames"));
            Ok((
                Target::Frames {
                    dir,
                    option: "-o (as frames: no ffmpeg)",
                },
                Some(out),
            ))
        }
    }
}

/// For each video frame `n` (at `n / fps` s, from 0), the recording frame it shows: the last one
/// whose time rounds to frame `n` or earlier (the first one before it starts).
fn schedule(times: &[f64], fps: f64) -> Result<Vec<usize>> {
    let slot = |t: f64| (t * fps).round() as i64;
    let last = slot(*times.last().context("no frames")?);
    if last < 0 {
        bail!(
            "every frame is before 0 s (the last at {:.3} s): nothing to show with the audio",
            times[times.len() - 1]
        );
    }
    let mut plan = Vec::with_capacity(last as usize + 1);
    let mut i = 0;
    for n in 0..=last {
        while i + 1 < times.len() && slot(times[i + 1]) <= n {
            i += 1;
        }
        plan.push(i);
    }
    Ok(plan)
}

fn io_reason(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".into(),
        std::io::ErrorKind::PermissionDenied => "no permission to read it".into(),
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_aligns_frames_to_video_time() {
        let t: Vec<f64> = (0..4).map(|i| i as f64 / 30.0).collect();
        assert_eq!(schedule(&t, 30.0).unwrap(), vec![0, 1, 2, 3]);
        // Starting at 0.1 s: the first frame is held for the three frames before it.
        let late: Vec<f64> = (3..6).map(|i| i as f64 / 30.0).collect();
        assert_eq!(schedule(&late, 30.0).unwrap(), vec![0, 0, 0, 0, 1, 2]);
        // A gap holds the frame before it; two frames in one slot show the later one.
        let gap = [0.0, 1.0 / 30.0, 4.0 / 30.0, 4.2 / 30.0];
        assert_eq!(schedule(&gap, 30.0).unwrap(), vec![0, 1, 1, 1, 3]);
        assert!(schedule(&[-1.0], 30.0).is_err());
    }
}
