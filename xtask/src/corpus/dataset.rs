//! The corpus on disk: plans every clip (sentence, voice, style, split), makes them on worker
//! threads, writes per clip a 16 kHz mono WAV, a motion recording and a phoneme timing file,
//! then the manifest, and checks what it wrote (lip closure, jaw, head statistics).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use facecast_protocol::clock::{FPS, SAMPLE_RATE};
use facecast_protocol::dataset::{
    self as format, audio_path, frames_for_samples, motion_path, phonemes_path, PhonemeEntry,
    PhonemeFile, Split, MANIFEST_FILE, MANIFEST_FORMAT, MANIFEST_VERSION, PHONEMES_FORMAT,
    PHONEMES_VERSION,
};
use facecast_protocol::{GroupKind, Recording};

use super::articulation::{self, lip_gap, Variation, CLOSED_GAP};
use super::audio;
use super::augment::{self, Augmentation};
use super::espeak::{self, Synthesis};
use super::festival;
use super::head;
use super::motion::{self, JAW_RAD_PER_OPEN};
use super::phonemes::{Phoneme, Segment};
use super::rng::Rng;
use super::styles::{self, Style};
use super::text;
use super::voices::{self, Voice};
use super::CorpusArgs;

/// Speech level of every clean clip: RMS over speech, dBFS.
const SPEECH_LEVEL_DB: f64 = -23.0;
/// espeak-ng's audio ends exactly at its end event (checked to a sample); festival's diphone
/// voices append the tail of their last pitch period, up to a few tens of milliseconds.
const ESPEAK_END_TOLERANCE_S: f64 = 0.002;
const FESTIVAL_END_TOLERANCE_S: f64 = 0.06;

const SALT_SENTENCES: u64 = 1;
const SALT_SPLIT: u64 = 2;
const SALT_VOICE: u64 = 3;
const SALT_CLIP: u64 = 4;
/// The warp draws have their own stream, so `--warp` leaves every other clip and variant as it was.
const SALT_WARP: u64 = 5;

/// One clip to make.
#[derive(Clone, Debug)]
struct Plan {
    index: usize,
    id: String,
    sentence: usize,
    text: String,
    voice: Voice,
    style: usize,
    split: Split,
}

/// One manifest entry as the corpus writes it: typed voice parameters and augmentations.
pub type ClipEntry = format::ClipEntry<Voice, Augmentation>;
/// The manifest as the corpus writes it.
type Manifest = format::Manifest<Style, Voice, Augmentation>;

/// Running statistics of the checks.
#[derive(Default, Clone, Debug)]
struct Stats {
    clips: usize,
    audio_s: f64,
    bilabials: usize,
    /// Bilabials with a closed frame within ±1 frame of their interval.
    bilabials_closed: usize,
    /// Frames whose time lies inside a p/b/m, and how many of them are closed.
    bilabial_frames: usize,
    bilabial_frames_closed: usize,
    /// Frames at the middle of a vowel, and how many of them are open.
    vowel_frames: usize,
    vowel_frames_open: usize,
    /// jaw x vs jawOpen: least squares through the origin and worst deviation.
    jaw_xy: f64,
    jaw_xx: f64,
    jaw_max_dev: f64,
    jaw_off_axis_max: f64,
    head_n: usize,
    head_sum: [f64; 3],
    head_sq: [f64; 3],
    phonemes: BTreeMap<Phoneme, usize>,
    end_mismatch_max: BTreeMap<&'static str, f64>,
    voices: BTreeMap<String, usize>,
    styles: [usize; styles::COUNT],
    /// Per style: frames, and sums of jawOpen, mouthSmile, mouthPucker.
    style_frames: [usize; styles::COUNT],
    style_sums: [[f64; 3]; styles::COUNT],
    /// Per engine, per timeline shift: (sum of vowel energy dB, vowels, sum of pause energy dB,
    /// pauses). Speech is loud in vowels and quiet in pauses only where the timeline is aligned.
    alignment: BTreeMap<&'static str, [(f64, usize, f64, usize); SHIFTS_MS.len()]>,
}

/// Timeline shifts (ms) for the alignment check.
const SHIFTS_MS: [f64; 7] = [-40.0, -20.0, -10.0, 0.0, 10.0, 20.0, 40.0];

/// Mean energy (dB) of `x` over `a..b` seconds, `None` if the interval is outside the audio.
fn interval_db(x: &[f32], a: f64, b: f64) -> Option<f64> {
    let sr = f64::from(SAMPLE_RATE);
    if a < 0.0 {
        return None;
    }
    let (i, j) = ((a * sr) as usize, ((b * sr) as usize).min(x.len()));
    if j <= i + 16 {
        return None;
    }
    let p = x[i..j].iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / (j - i) as f64;
    Some(10.0 * p.max(1e-12).log10())
}

/// Vowel-vs-pause energy at each shift of the timeline: interior pauses of at least 80 ms (their
/// middle part) against vowels of at least 60 ms.
fn alignment(x: &[f32], segments: &[Segment]) -> [(f64, usize, f64, usize); SHIFTS_MS.len()] {
    let mut out = [(0.0, 0, 0.0, 0); SHIFTS_MS.len()];
    let last = segments.len().saturating_sub(1);
    for (k, shift) in SHIFTS_MS.iter().enumerate() {
        let d = shift / 1000.0;
        for (i, seg) in segments.iter().enumerate() {
            let len = seg.end - seg.start;
            if seg.phoneme.is_vowel() && len >= 0.06 {
                if let Some(db) = interval_db(x, seg.start + d, seg.end + d) {
                    out[k].0 += db;
                    out[k].1 += 1;
                }
            } else if seg.phoneme == Phoneme::SIL && i > 0 && i < last && len >= 0.08 {
                if let Some(db) = interval_db(x, seg.start + 0.02 + d, seg.end - 0.02 + d) {
                    out[k].2 += db;
                    out[k].3 += 1;
                }
            }
        }
    }
    out
}

impl Stats {
    fn merge(&mut self, o: &Stats) {
        self.clips += o.clips;
        self.audio_s += o.audio_s;
        self.bilabials += o.bilabials;
        self.bilabials_closed += o.bilabials_closed;
        self.bilabial_frames += o.bilabial_frames;
        self.bilabial_frames_closed += o.bilabial_frames_closed;
        self.vowel_frames += o.vowel_frames;
        self.vowel_frames_open += o.vowel_frames_open;
        self.jaw_xy += o.jaw_xy;
        self.jaw_xx += o.jaw_xx;
        self.jaw_max_dev = self.jaw_max_dev.max(o.jaw_max_dev);
        self.jaw_off_axis_max = self.jaw_off_axis_max.max(o.jaw_off_axis_max);
        self.head_n += o.head_n;
        for a in 0..3 {
            self.head_sum[a] += o.head_sum[a];
            self.head_sq[a] += o.head_sq[a];
        }
        for (p, n) in &o.phonemes {
            *self.phonemes.entry(*p).or_default() += n;
        }
        for (k, v) in &o.end_mismatch_max {
            let e = self.end_mismatch_max.entry(k).or_default();
            *e = e.max(*v);
        }
        for (k, v) in &o.voices {
            *self.voices.entry(k.clone()).or_default() += v;
        }
        for i in 0..styles::COUNT {
            self.styles[i] += o.styles[i];
            self.style_frames[i] += o.style_frames[i];
            for c in 0..3 {
                self.style_sums[i][c] += o.style_sums[i][c];
            }
        }
        for (k, v) in &o.alignment {
            let e = self
                .alignment
                .entry(k)
                .or_insert([(0.0, 0, 0.0, 0); SHIFTS_MS.len()]);
            for (a, b) in e.iter_mut().zip(v) {
                a.0 += b.0;
                a.1 += b.1;
                a.2 += b.2;
                a.3 += b.3;
            }
        }
    }
}

/// Checks one written clip against its phoneme timeline and accumulates statistics. Reads the
/// recording back from disk, so the numbers describe the files, not the generator's memory.
fn check_clip(rec: &Recording, segments: &[Segment]) -> Result<Stats> {
    let mut s = Stats::default();
    let frames = rec.frames();
    let n = frames.len();
    let mouths: Vec<articulation::Mouth> =
        frames.iter().map(motion::mouth_of).collect::<Result<_>>()?;
    let closed = |k: usize| mouths.get(k).is_some_and(|m| lip_gap(m) < CLOSED_GAP);
    let fps = f64::from(FPS);
    for seg in segments {
        if seg.phoneme.is_bilabial() {
            s.bilabials += 1;
            let a = ((seg.start * fps).ceil() as i64 - 1).max(0) as usize;
            let b = (((seg.end * fps).floor() as i64) + 1).max(0) as usize;
            if (a..=b.min(n.saturating_sub(1))).any(closed) {
                s.bilabials_closed += 1;
            }
            let mut k = (seg.start * fps).ceil() as usize;
            while (k as f64) / fps <= seg.end && k < n {
                s.bilabial_frames += 1;
                if closed(k) {
                    s.bilabial_frames_closed += 1;
                }
                k += 1;
            }
        } else if seg.phoneme.is_vowel() && seg.end - seg.start > 0.05 {
            let k = (0.5 * (seg.start + seg.end) * fps).round() as usize;
            if k < n {
                s.vowel_frames += 1;
                if !closed(k) {
                    s.vowel_frames_open += 1;
                }
            }
        }
        *s.phonemes.entry(seg.phoneme).or_default() += 1;
    }
    for (f, m) in frames.iter().zip(&mouths) {
        let jaw = f
            .group(GroupKind::Jaw)
            .ok_or_else(|| anyhow!("frame {} has no jaw group", f.index()))?;
        let x = m.jaw_open;
        let y = f64::from(jaw[0]);
        s.jaw_xy += x * y;
        s.jaw_xx += x * x;
        s.jaw_max_dev = s.jaw_max_dev.max((y - JAW_RAD_PER_OPEN * x).abs());
        s.jaw_off_axis_max = s
            .jaw_off_axis_max
            .max(f64::from(jaw[1].abs().max(jaw[2].abs())));
        let neck = f
            .group(GroupKind::Neck)
            .ok_or_else(|| anyhow!("frame {} has no neck group", f.index()))?;
        for (a, &v) in neck.iter().enumerate().take(3) {
            let v = f64::from(v);
            s.head_sum[a] += v;
            s.head_sq[a] += v * v;
        }
        s.head_n += 1;
    }
    Ok(s)
}

fn split_sentences(n: usize, share: f64, rng: &mut Rng) -> Vec<Split> {
    let mut order: Vec<usize> = (0..n).collect();
    rng.shuffle(&mut order);
    let k = if n >= 3 {
        ((n as f64 * share).round() as usize).max(1)
    } else {
        0
    };
    let mut split = vec![Split::Train; n];
    for (rank, &i) in order.iter().enumerate() {
        if rank < k {
            split[i] = Split::Test;
        } else if rank < 2 * k {
            split[i] = Split::Validation;
        }
    }
    split
}

fn plan(args: &CorpusArgs) -> Result<Vec<Plan>> {
    let words = text::load_words(&args.words)?;
    let lex = text::Lexicon::new(words);
    let sentences = text::sentences(
        args.sentences,
        &lex,
        &mut Rng::derive(args.seed, SALT_SENTENCES, 0),
    );
    if sentences.len() < args.sentences {
        bail!(
            "could only make {} distinct sentences of the {} asked for",
            sentences.len(),
            args.sentences
        );
    }
    let splits = split_sentences(
        sentences.len(),
        args.holdout_share,
        &mut Rng::derive(args.seed, SALT_SPLIT, 0),
    );
    let mut plans = Vec::new();
    // Styles rotate within each split so every split has all eight in equal shares.
    let mut style_counter: BTreeMap<Split, usize> = BTreeMap::new();
    let mut next_style = |split: Split| {
        let c = style_counter.entry(split).or_default();
        let s = *c % styles::COUNT;
        *c += 1;
        s
    };
    for (i, (text, &split)) in sentences.iter().zip(&splits).enumerate() {
        let mut rng = Rng::derive(args.seed, SALT_VOICE, i as u64);
        let voice = voices::draw(&mut rng, &args.held_out, false, voices::festival_turn(i))
            .ok_or_else(|| anyhow!("every voice is held out; no training voices are left"))?;
        plans.push(Plan {
            index: plans.len(),
            id: format!("s{i:04}-{}", split.name()),
            sentence: i,
            text: text.clone(),
            voice,
            style: next_style(split),
            split,
        });
        if split == Split::Test && !args.held_out.is_empty() {
            let turn = plans
                .iter()
                .filter(|p: &&Plan| p.split == Split::TestVoice)
                .count();
            let voice = voices::draw(&mut rng, &args.held_out, true, turn % 2 == 1)
                .ok_or_else(|| anyhow!("no voice matches --held-out-voice {:?}", args.held_out))?;
            plans.push(Plan {
                index: plans.len(),
                id: format!("s{i:04}-test_voice"),
                sentence: i,
                text: text.clone(),
                voice,
                style: next_style(Split::TestVoice),
                split: Split::TestVoice,
            });
        }
    }
    Ok(plans)
}

/// Makes and writes one clip (and its augmented variants) from its synthesis.
fn make_clip(
    plan: &Plan,
    synth: Synthesis,
    args: &CorpusArgs,
    out: &Path,
) -> Result<(Vec<ClipEntry>, Stats)> {
    let engine = match plan.voice {
        Voice::Espeak { .. } => "espeak-ng",
        Voice::Festival { .. } => "festival",
    };
    let mut samples = audio::resample(&synth.samples, synth.sample_rate, SAMPLE_RATE)?;
    if samples.is_empty() {
        bail!(
            "{}: {engine} produced no audio for {:?}",
            plan.id,
            plan.text
        );
    }
    let duration = samples.len() as f64 / f64::from(SAMPLE_RATE);
    let mismatch = duration - synth.last_event_end;
    let tolerance = if engine == "espeak-ng" {
        ESPEAK_END_TOLERANCE_S
    } else {
        FESTIVAL_END_TOLERANCE_S
    };
    // Audio may run on past the last event only by the variant's declared echo.
    if mismatch > tolerance + synth.echo_tail || mismatch < -tolerance {
        bail!(
            "{}: {engine}'s timeline ends at {:.4} s but its audio lasts {duration:.4} s ({} voice {}); the timings cannot be trusted",
            plan.id,
            synth.last_event_end,
            engine,
            plan.voice.id()
        );
    }
    // Make the timeline cover exactly the audio: the tail past the last event is silence.
    let mut segments = synth.segments;
    if let Some(last) = segments.last_mut() {
        if last.phoneme == Phoneme::SIL || mismatch < 0.0 {
            last.end = duration;
        } else {
            let start = last.end;
            segments.push(Segment {
                phoneme: Phoneme::SIL,
                source: "(tail)".into(),
                start,
                end: duration,
            });
        }
    }
    segments.retain(|s| s.start < duration);
    super::phonemes::check_timeline(&segments)?;

    // One level for every clean clip; the gain augmentation varies it.
    let level = audio::speech_rms(&samples);
    if level > 0.0 {
        let mut g = 10f64.powf(SPEECH_LEVEL_DB / 20.0) / level;
        let peak = samples.iter().fold(0.0f32, |m, s| m.max(s.abs()));
        if f64::from(peak) * g > 0.95 {
            g = 0.95 / f64::from(peak);
        }
        samples
            .iter_mut()
            .for_each(|s| *s = (f64::from(*s) * g) as f32);
    }

    let mut rng = Rng::derive(args.seed, SALT_CLIP, plan.index as u64);
    let style = &styles::all()[plan.style];
    let frames = frames_for_samples(samples.len());
    let variation = Variation {
        openness: rng.range(0.9, 1.1),
        rounding: rng.range(0.9, 1.1),
        tempo: rng.range(0.9, 1.1),
    };
    let mouth = articulation::animate(&segments, style, &variation, frames);
    let prosody = audio::prosody(&samples);
    let head = head::animate(&prosody, style, &mut rng);

    let mut meta = serde_json::Map::new();
    meta.insert("clip".into(), plan.id.clone().into());
    meta.insert("text".into(), plan.text.clone().into());
    meta.insert("voice".into(), plan.voice.id().into());
    meta.insert("style".into(), plan.style.into());
    meta.insert("style_name".into(), style.name.into());
    meta.insert(
        "source".into(),
        "facecast xtask corpus: procedural JALI-style targets from synthesizer phoneme timings"
            .into(),
    );
    let rec = motion::recording(&mouth, &head.neck, &head.brow, meta)?;

    let wav_rel = audio_path(&plan.id);
    let motion_rel = motion_path(&plan.id);
    let phon_rel = phonemes_path(&plan.id);
    audio::write_wav(&out.join(&wav_rel), &samples, SAMPLE_RATE)?;
    rec.save(&out.join(&motion_rel))
        .map_err(|e| anyhow!("writing {motion_rel}: {e}"))?;
    let pf = PhonemeFile {
        format: PHONEMES_FORMAT.into(),
        version: PHONEMES_VERSION,
        clip: Some(plan.id.clone()),
        text: Some(plan.text.clone()),
        voice: Some(plan.voice.id()),
        source: Some(match engine {
            "espeak-ng" => "espeak-ng phoneme events (libespeak-ng espeak_SetSynthCallback, espeakEVENT_PHONEME sample positions)".into(),
            _ => "festival Segment relation of the synthesised utterance (item end times)".into(),
        }),
        duration_s: Some(duration),
        last_event_end_s: Some(synth.last_event_end),
        phonemes: segments.iter().map(phoneme_entry).collect(),
    };
    std::fs::write(out.join(&phon_rel), serde_json::to_string_pretty(&pf)?)
        .with_context(|| format!("writing {phon_rel}"))?;

    // Check what is on disk.
    let back = Recording::load(&out.join(&motion_rel)).map_err(|e| anyhow!("{e}"))?;
    if back.frames().len() != frames {
        bail!(
            "{}: wrote {frames} frames, read {}",
            plan.id,
            back.frames().len()
        );
    }
    let mut stats = check_clip(&back, &segments)?;
    stats.clips = 1;
    stats.audio_s = duration;
    let key = if synth.echo_tail > 0.0 {
        "espeak-ng (variants with echo)"
    } else {
        engine
    };
    stats.end_mismatch_max.insert(key, mismatch.abs());
    stats.voices.insert(plan.voice.id(), 1);
    stats.styles[plan.style] = 1;
    stats.style_frames[plan.style] = back.frames().len();
    for m in back.frames().iter().map(motion::mouth_of) {
        let m = m?;
        let sums = &mut stats.style_sums[plan.style];
        sums[0] += m.jaw_open;
        sums[1] += 0.5 * (m.smile[0] + m.smile[1]);
        sums[2] += m.pucker;
    }
    stats
        .alignment
        .insert(engine, alignment(&samples, &segments));

    let entry = ClipEntry {
        id: plan.id.clone(),
        split: plan.split,
        sentence: Some(plan.sentence),
        text: Some(plan.text.clone()),
        voice: Some(plan.voice.id()),
        voice_params: Some(plan.voice.clone()),
        style: plan.style,
        duration_s: Some(duration),
        frames: Some(frames),
        audio: wav_rel,
        motion: motion_rel,
        phonemes: Some(phon_rel),
        augmentation: None,
        source: None,
    };
    let mut entries = vec![entry.clone()];
    if plan.split == Split::Train && (args.augment > 0 || args.warp > 0) {
        let kinds = augment::plan(&mut rng);
        let rotation =
            (0..args.augment).map(|j| &kinds[(plan.sentence * args.augment + j) % kinds.len()]);
        let warps = augment::warp_plan(
            args.warp,
            &mut Rng::derive(args.seed, SALT_WARP, plan.index as u64),
        );
        for kind in rotation.chain(&warps) {
            let (y, applied) = augment::apply(&samples, kind, &mut rng);
            let id = format!("{}-{}", plan.id, applied.tag());
            let rel = audio_path(&id);
            audio::write_wav(&out.join(&rel), &y, SAMPLE_RATE)?;
            entries.push(ClipEntry {
                id,
                audio: rel,
                augmentation: Some(applied),
                source: Some(plan.id.clone()),
                ..entry.clone()
            });
        }
    }
    if plan.split == Split::Test && args.noisy_test {
        for snr_db in [36.0, 24.0] {
            let aug = Augmentation::Noise { snr_db, pink: 0.5 };
            let (y, applied) = augment::apply(&samples, &aug, &mut rng);
            let id = format!("{}-{}", plan.id, applied.tag());
            let rel = audio_path(&id);
            audio::write_wav(&out.join(&rel), &y, SAMPLE_RATE)?;
            entries.push(ClipEntry {
                id,
                audio: rel,
                augmentation: Some(applied),
                source: Some(plan.id.clone()),
                ..entry.clone()
            });
        }
    }
    Ok((entries, stats))
}

/// A timeline segment as the phoneme file stores it: the phoneme by name, the synthesizer's
/// own symbol next to it.
fn phoneme_entry(seg: &Segment) -> PhonemeEntry {
    PhonemeEntry {
        phoneme: seg.phoneme.name().into(),
        source: Some(seg.source.clone()),
        start: seg.start,
        end: seg.end,
    }
}

enum Work {
    Espeak(usize),
    Festival(Vec<usize>),
}

/// Builds the whole corpus; returns the printed summary.
pub fn build(args: &CorpusArgs) -> Result<String> {
    let started = Instant::now();
    let out = &args.out;
    if out.join(MANIFEST_FILE).exists() && !args.overwrite {
        bail!(
            "{} already holds a corpus (manifest.json); pass --overwrite to replace it",
            out.display()
        );
    }
    if out.exists() && args.overwrite {
        for sub in ["clips", ".work"] {
            let p = out.join(sub);
            if p.exists() {
                std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
            }
        }
    }
    std::fs::create_dir_all(out.join("clips"))
        .with_context(|| format!("creating {}", out.display()))?;
    let plans = plan(args)?;

    // festival runs as batches (one process each, voice loading amortised); espeak per clip.
    let mut work = Vec::new();
    let mut fest: Vec<usize> = plans
        .iter()
        .filter(|p| matches!(p.voice, Voice::Festival { .. }))
        .map(|p| p.index)
        .collect();
    fest.sort_by_key(|&i| (plans[i].voice.id(), i));
    for chunk in fest.chunks(16) {
        work.push(Work::Festival(chunk.to_vec()));
    }
    for p in plans
        .iter()
        .filter(|p| matches!(p.voice, Voice::Espeak { .. }))
    {
        work.push(Work::Espeak(p.index));
    }

    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Vec<ClipEntry>, Stats)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let total = plans.len();
    let work_dir = out.join(".work");
    std::thread::scope(|scope| {
        for _ in 0..args.jobs {
            scope.spawn(|| loop {
                if failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(item) = work.get(i) else { return };
                let r = (|| -> Result<()> {
                    let made: Vec<(usize, Synthesis)> = match item {
                        Work::Espeak(p) => {
                            let plan = &plans[*p];
                            let Voice::Espeak {
                                name,
                                rate,
                                pitch,
                                range,
                            } = &plan.voice
                            else {
                                bail!("plan {} is not an espeak clip", plan.id);
                            };
                            vec![(
                                *p,
                                espeak::synthesize(&plan.text, name, *rate, *pitch, *range)?,
                            )]
                        }
                        Work::Festival(ps) => {
                            let jobs: Vec<festival::Job> = ps
                                .iter()
                                .map(|&p| match &plans[p].voice {
                                    Voice::Festival {
                                        name,
                                        stretch,
                                        f0_mean,
                                        f0_std,
                                        semitones,
                                    } => Ok(festival::Job {
                                        voice: name.clone(),
                                        text: plans[p].text.clone(),
                                        stretch: *stretch,
                                        f0_mean: *f0_mean,
                                        f0_std: *f0_std,
                                        semitones: *semitones,
                                    }),
                                    _ => {
                                        Err(anyhow!("plan {} is not a festival clip", plans[p].id))
                                    }
                                })
                                .collect::<Result<_>>()?;
                            let dir = work_dir.join(format!("batch{i}"));
                            std::fs::create_dir_all(&dir)?;
                            let s = festival::synthesize_batch(&jobs, &dir)?;
                            let _ = std::fs::remove_dir_all(&dir);
                            ps.iter().copied().zip(s).collect()
                        }
                    };
                    for (p, synth) in made {
                        let (entries, stats) = make_clip(&plans[p], synth, args, out)
                            .with_context(|| {
                                format!(
                                    "clip {} ({:?}, {})",
                                    plans[p].id,
                                    plans[p].text,
                                    plans[p].voice.id()
                                )
                            })?;
                        results
                            .lock()
                            .map_err(|_| anyhow!("result lock poisoned"))?
                            .push((p, entries, stats));
                        let d = done.fetch_add(1, Ordering::SeqCst) + 1;
                        if d.is_multiple_of(25) || d == total {
                            eprintln!(
                                "corpus: {d}/{total} clips ({:.1} s)",
                                started.elapsed().as_secs_f64()
                            );
                        }
                    }
                    Ok(())
                })();
                if let Err(e) = r {
                    if let Ok(mut f) = failure.lock() {
                        f.get_or_insert(e);
                    }
                    return;
                }
            });
        }
    });
    if let Some(e) = failure
        .into_inner()
        .map_err(|_| anyhow!("failure lock poisoned"))?
    {
        return Err(e);
    }
    let _ = std::fs::remove_dir_all(&work_dir);
    let mut results = results
        .into_inner()
        .map_err(|_| anyhow!("result lock poisoned"))?;
    results.sort_by_key(|r| r.0);
    let mut clips = Vec::new();
    let mut stats = Stats::default();
    for (_, entries, s) in results {
        clips.extend(entries);
        stats.merge(&s);
    }
    let mut splits: BTreeMap<String, usize> = BTreeMap::new();
    for c in &clips {
        *splits.entry(c.split.name().to_string()).or_default() += 1;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        sample_rate: SAMPLE_RATE,
        fps: f64::from(FPS),
        layout: motion::layout()?,
        styles: styles::all().to_vec(),
        held_out_voices: args.held_out.clone(),
        splits,
        generator: Some(serde_json::json!({
            "tool": "cargo xtask corpus",
            "seed": args.seed,
            "sentences": args.sentences,
            "augment": args.augment,
            "warp": args.warp,
            "holdout_share": args.holdout_share,
            "noisy_test": args.noisy_test,
            "jaw_rad_per_open": JAW_RAD_PER_OPEN,
            "closed_lip_gap": CLOSED_GAP,
            "seconds": elapsed,
        })),
        clips,
    };
    let manifest_path = out.join(MANIFEST_FILE);
    std::fs::write(&manifest_path, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("writing {}", manifest_path.display()))?;
    summary(&stats, &manifest.clips, elapsed, out)
}

fn summary(s: &Stats, clips: &[ClipEntry], elapsed: f64, out: &Path) -> Result<String> {
    let mut r = String::new();
    let mut by_split: BTreeMap<&str, (usize, f64)> = BTreeMap::new();
    for c in clips {
        let e = by_split.entry(c.split.name()).or_default();
        e.0 += 1;
        e.1 += c.duration_s.unwrap_or(0.0);
    }
    writeln!(r, "corpus written to {}", out.display())?;
    writeln!(
        r,
        "  {} synthesised clips, {:.1} s of speech, {} manifest entries with augmentation, made in {:.1} s",
        s.clips,
        s.audio_s,
        clips.len(),
        elapsed
    )?;
    for (k, (n, d)) in &by_split {
        writeln!(r, "  split {k}: {n} clips, {d:.1} s")?;
    }
    writeln!(r, "  voices: {} distinct", s.voices.len())?;
    let fest: usize = s
        .voices
        .iter()
        .filter(|(k, _)| k.starts_with("festival:"))
        .map(|(_, v)| v)
        .sum();
    writeln!(
        r,
        "    festival clips {fest}, espeak-ng clips {}",
        s.clips - fest
    )?;
    writeln!(r, "  styles (clips each): {:?}", s.styles)?;
    for (k, v) in &s.end_mismatch_max {
        writeln!(
            r,
            "  {k}: audio length vs last timing event, worst |difference| {:.4} s",
            v
        )?;
    }
    writeln!(r, "  timeline alignment (mean vowel energy − mean pause energy, dB) by shift of the timeline:")?;
    for (engine, v) in &s.alignment {
        let cells: Vec<String> = SHIFTS_MS
            .iter()
            .zip(v)
            .map(|(sh, (ve, vn, pe, pn))| {
                let c = ve / (*vn).max(1) as f64 - pe / (*pn).max(1) as f64;
                format!("{sh:+.0} ms {c:.1}")
            })
            .collect();
        writeln!(
            r,
            "    {engine} ({} vowels, {} pauses): {}",
            v[3].1,
            v[3].3,
            cells.join(", ")
        )?;
    }
    writeln!(r, "  styles (mean jawOpen, smile, pucker):")?;
    for st in styles::all() {
        let n = s.style_frames[st.id].max(1) as f64;
        let m = s.style_sums[st.id];
        writeln!(
            r,
            "    {} {:<8} {:.3} {:.3} {:.3}",
            st.id,
            st.name,
            m[0] / n,
            m[1] / n,
            m[2] / n
        )?;
    }
    let ratio = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    writeln!(
        r,
        "  lip closure: {}/{} p/b/m with closed lips within ±1 frame (recall {:.3}); {}/{} frames inside p/b/m closed ({:.3})",
        s.bilabials_closed,
        s.bilabials,
        ratio(s.bilabials_closed, s.bilabials),
        s.bilabial_frames_closed,
        s.bilabial_frames,
        ratio(s.bilabial_frames_closed, s.bilabial_frames)
    )?;
    writeln!(
        r,
        "  vowel mid-frames open: {}/{} ({:.3})",
        s.vowel_frames_open,
        s.vowel_frames,
        ratio(s.vowel_frames_open, s.vowel_frames)
    )?;
    writeln!(
        r,
        "  FLAME jaw x vs jawOpen: slope {:.4} rad per unit (least squares), worst deviation from {JAW_RAD_PER_OPEN}·jawOpen {:.2e} rad, |jaw y|,|jaw z| ≤ {:.1e}",
        if s.jaw_xx > 0.0 { s.jaw_xy / s.jaw_xx } else { f64::NAN },
        s.jaw_max_dev,
        s.jaw_off_axis_max
    )?;
    let n = s.head_n.max(1) as f64;
    let std: Vec<String> = (0..3)
        .map(|a| {
            let m = s.head_sum[a] / n;
            format!("{:.4}", (s.head_sq[a] / n - m * m).max(0.0).sqrt())
        })
        .collect();
    writeln!(
        r,
        "  head (FLAME neck) std per axis x, y, z: {} rad",
        std.join(", ")
    )?;
    let missing: Vec<&str> = Phoneme::ALL
        .iter()
        .filter(|p| !s.phonemes.contains_key(p))
        .map(|p| p.name())
        .collect();
    writeln!(
        r,
        "  phoneme coverage: {}/{} ARPAbet phonemes{}",
        Phoneme::ALL.len() - missing.len(),
        Phoneme::ALL.len(),
        if missing.is_empty() {
            String::new()
        } else {
            format!(" (missing {})", missing.join(" "))
        }
    )?;
    let bil: usize = [Phoneme::P, Phoneme::B, Phoneme::M]
        .iter()
        .map(|p| s.phonemes.get(p).copied().unwrap_or(0))
        .sum();
    let all: usize = s
        .phonemes
        .iter()
        .filter(|(p, _)| **p != Phoneme::SIL)
        .map(|(_, v)| v)
        .sum();
    writeln!(
        r,
        "  bilabials: {bil} of {all} phonemes ({:.1} %)",
        100.0 * ratio(bil, all)
    )?;
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corpus::articulation::Mouth;

    #[test]
    fn alignment_check_peaks_at_the_true_timeline() {
        // 0.3 s silence, 0.3 s tone, 0.2 s silence, 0.3 s tone, 0.2 s silence.
        let mut x = vec![0.0f32; 4800];
        let tone = |n: usize| (0..n).map(|i| (0.3 * (i as f64 * 0.07).sin()) as f32);
        x.extend(tone(4800));
        x.extend(vec![0.0; 3200]);
        x.extend(tone(4800));
        x.extend(vec![0.0; 3200]);
        let seg = |p, a, b| Segment {
            phoneme: p,
            source: String::new(),
            start: a,
            end: b,
        };
        let segs = vec![
            seg(Phoneme::SIL, 0.0, 0.3),
            seg(Phoneme::AA, 0.3, 0.6),
            seg(Phoneme::SIL, 0.6, 0.8),
            seg(Phoneme::AA, 0.8, 1.1),
            seg(Phoneme::SIL, 1.1, 1.3),
        ];
        let a = alignment(&x, &segs);
        let contrast: Vec<f64> = a
            .iter()
            .map(|(v, vn, p, pn)| v / *vn as f64 - p / *pn as f64)
            .collect();
        let zero = SHIFTS_MS.iter().position(|&s| s == 0.0).unwrap();
        assert!(contrast[zero] > 80.0, "{contrast:?}");
        assert!(
            contrast[0] < contrast[zero] - 10.0 && contrast[6] < contrast[zero] - 10.0,
            "{contrast:?}"
        );
    }

    #[test]
    fn sentence_splits_are_disjoint_and_sized() {
        let s = split_sentences(100, 0.1, &mut Rng::new(1));
        let count = |k| s.iter().filter(|&&x| x == k).count();
        assert_eq!(count(Split::Test), 10);
        assert_eq!(count(Split::Validation), 10);
        assert_eq!(count(Split::Train), 80);
        let tiny = split_sentences(3, 0.1, &mut Rng::new(1));
        assert_eq!(tiny.iter().filter(|&&x| x == Split::Train).count(), 1);
    }

    #[test]
    fn closure_check_counts_open_bilabials() {
        // Two frames, a bilabial over frame 1: closed lips pass, open lips fail.
        let seg = vec![
            Segment {
                phoneme: Phoneme::SIL,
                source: String::new(),
                start: 0.0,
                end: 0.03,
            },
            Segment {
                phoneme: Phoneme::M,
                source: String::new(),
                start: 0.03,
                end: 0.04,
            },
            Segment {
                phoneme: Phoneme::SIL,
                source: String::new(),
                start: 0.04,
                end: 0.2,
            },
        ];
        let mk = |m: Mouth| {
            motion::recording(
                &vec![m; 6],
                &[[0.0; 3]; 6],
                &[0.0; 6],
                serde_json::Map::new(),
            )
            .unwrap()
        };
        let open = Mouth {
            jaw_open: 0.4,
            ..Mouth::default()
        };
        let s = check_clip(&mk(open.clone()), &seg).unwrap();
        assert_eq!((s.bilabials, s.bilabials_closed), (1, 0));
        let closed = Mouth {
            jaw_open: 0.05,
            mouth_close: 0.05,
            ..Mouth::default()
        };
        let s = check_clip(&mk(closed), &seg).unwrap();
        assert_eq!((s.bilabials, s.bilabials_closed), (1, 1));
        assert!((s.jaw_xy / s.jaw_xx - JAW_RAD_PER_OPEN).abs() < 1e-6);
    }

    /// The manifest and phoneme file JSON, field for field and byte for byte as the corpus wrote
    /// them before the format moved to `facecast_protocol::dataset` (captured from that code).
    #[test]
    fn written_json_is_unchanged() {
        let clean = ClipEntry {
            id: "s0002-train".into(),
            split: Split::Train,
            sentence: Some(2),
            text: Some("Bob may pay.".into()),
            voice: Some("espeak:en+f3".into()),
            voice_params: Some(Voice::Espeak {
                name: "en+f3".into(),
                rate: 171,
                pitch: 44,
                range: 60,
            }),
            style: 3,
            duration_s: Some(2.54),
            frames: Some(77),
            audio: audio_path("s0002-train"),
            motion: motion_path("s0002-train"),
            phonemes: Some(phonemes_path("s0002-train")),
            augmentation: None,
            source: None,
        };
        let aug = ClipEntry {
            id: "s0002-train-noise24".into(),
            audio: audio_path("s0002-train-noise24"),
            augmentation: Some(Augmentation::Noise {
                snr_db: 24.0,
                pink: 0.31,
            }),
            source: Some("s0002-train".into()),
            ..clean.clone()
        };
        let fest = ClipEntry {
            id: "s0003-test_voice".into(),
            split: Split::TestVoice,
            voice_params: Some(Voice::Festival {
                name: "kal_diphone".into(),
                stretch: 1.1,
                f0_mean: 105.0,
                f0_std: 14.5,
                semitones: -1.0,
            }),
            ..clean.clone()
        };
        let clips = vec![clean, aug, fest];
        let mut splits: BTreeMap<String, usize> = BTreeMap::new();
        for c in &clips {
            *splits.entry(c.split.name().to_string()).or_default() += 1;
        }
        let manifest = Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            sample_rate: SAMPLE_RATE,
            fps: f64::from(FPS),
            layout: motion::layout().unwrap(),
            styles: styles::all()[..2].to_vec(),
            held_out_voices: vec![
                "festival:ked_diphone".to_string(),
                "espeak:en-gb-x-gbcwmd".to_string(),
            ],
            splits,
            generator: Some(serde_json::json!({
                "tool": "cargo xtask corpus",
                "seed": 7,
                "closed_lip_gap": CLOSED_GAP,
                "seconds": 1.25,
            })),
            clips,
        };
        assert_eq!(serde_json::to_string(&manifest).unwrap(), MANIFEST_JSON);
        let seg = |phoneme, source: &str, start, end| Segment {
            phoneme,
            source: source.into(),
            start,
            end,
        };
        let pf = PhonemeFile {
            format: PHONEMES_FORMAT.into(),
            version: PHONEMES_VERSION,
            clip: Some("s0002-train".into()),
            text: Some("Bob may pay.".into()),
            voice: Some("espeak:en+f3".into()),
            source: Some("espeak-ng phoneme events".into()),
            duration_s: Some(2.54),
            last_event_end_s: Some(2.5399375),
            phonemes: [
                seg(Phoneme::SIL, "(lead)", 0.0, 0.048),
                seg(Phoneme::P, "p", 0.048, 0.086),
                seg(Phoneme::SIL, "", 0.086, 2.54),
            ]
            .iter()
            .map(phoneme_entry)
            .collect(),
        };
        assert_eq!(serde_json::to_string(&pf).unwrap(), PHONEMES_JSON);
    }

    const MANIFEST_JSON: &str = r#"{"format":"facecast-dataset","version":1,"sample_rate":16000,"fps":30.0,"layout":{"groups":[{"kind":"neck"},{"kind":"jaw"},{"kind":"arkit"}]},"styles":[{"id":0,"name":"neutral","openness":1.0,"smile_bias":0.0,"sharpness":1.0,"rounding":1.0,"press":0.4,"bilabial_jaw":0.06,"asymmetry":0.0,"head_gain":1.0,"brow_gain":0.6},{"id":1,"name":"wide","openness":1.45,"smile_bias":0.05,"sharpness":1.1,"rounding":0.9,"press":0.35,"bilabial_jaw":0.09,"asymmetry":0.0,"head_gain":1.15,"brow_gain":0.9}],"held_out_voices":["festival:ked_diphone","espeak:en-gb-x-gbcwmd"],"splits":{"test_voice":1,"train":2},"generator":{"closed_lip_gap":0.02,"seconds":1.25,"seed":7,"tool":"cargo xtask corpus"},"clips":[{"id":"s0002-train","split":"train","sentence":2,"text":"Bob may pay.","voice":"espeak:en+f3","voice_params":{"engine":"espeak","name":"en+f3","rate":171,"pitch":44,"range":60},"style":3,"duration_s":2.54,"frames":77,"audio":"clips/s0002-train.wav","motion":"clips/s0002-train.motion.json","phonemes":"clips/s0002-train.phonemes.json"},{"id":"s0002-train-noise24","split":"train","sentence":2,"text":"Bob may pay.","voice":"espeak:en+f3","voice_params":{"engine":"espeak","name":"en+f3","rate":171,"pitch":44,"range":60},"style":3,"duration_s":2.54,"frames":77,"audio":"clips/s0002-train-noise24.wav","motion":"clips/s0002-train.motion.json","phonemes":"clips/s0002-train.phonemes.json","augmentation":{"kind":"noise","snr_db":24.0,"pink":0.31},"source":"s0002-train"},{"id":"s0003-test_voice","split":"test_voice","sentence":2,"text":"Bob may pay.","voice":"espeak:en+f3","voice_params":{"engine":"festival","name":"kal_diphone","stretch":1.1,"f0_mean":105.0,"f0_std":14.5,"semitones":-1.0},"style":3,"duration_s":2.54,"frames":77,"audio":"clips/s0002-train.wav","motion":"clips/s0002-train.motion.json","phonemes":"clips/s0002-train.phonemes.json"}]}"#;
    const PHONEMES_JSON: &str = r#"{"format":"facecast-phonemes","version":1,"clip":"s0002-train","text":"Bob may pay.","voice":"espeak:en+f3","source":"espeak-ng phoneme events","duration_s":2.54,"last_event_end_s":2.5399375,"phonemes":[{"phoneme":"SIL","source":"(lead)","start":0.0,"end":0.048},{"phoneme":"P","source":"p","start":0.048,"end":0.086},{"phoneme":"SIL","source":"","start":0.086,"end":2.54}]}"#;
}
