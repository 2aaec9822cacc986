//! Holistic synthesis (3DiFACE): Wav2Vec2 features → face diffusion (classifier-free guidance,
//! in-painting of known frames) ‖ head SGDiff (known frames as sparse guidance), over one window.
//! The offline renderer and the streaming engine both run windows through [`Holistic`].

pub mod bundle;
pub mod render;
pub mod streaming;

use std::path::Path;
use std::sync::Arc;

use candle_core::{Device, Tensor};
use facecast_protocol::{Group, GroupKind, Layout};

use crate::diffusion::noise::NoiseConfig;
use crate::diffusion::sampler::{DiffusionConfig, FaceInpaint, HeadGuide, Sampler, Sampling};
use crate::models::face_unet::FaceUnet;
use crate::models::head_unet::HeadUnet;
use crate::models::manifest::{load_manifest, LoadedModel, ModelManifest};
use crate::models::wav2vec2::{Wav2Vec2Config, Wav2Vec2Model};
use crate::{Error, Result};

pub use bundle::Bundle;

/// What the user chooses per run.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// Which diffusion steps to run.
    pub sampling: Sampling,
    /// Classifier-free guidance scale s: `uncond + s·(cond − uncond)`; 1 = conditional only.
    pub guidance: f64,
    /// Seed of the diffusion noise (per-window seeds derive from it when streaming).
    pub seed: u64,
    /// Speaking style (identity class of the face model).
    pub identity: usize,
    /// Generate head motion (when the bundle has a head model).
    pub head: bool,
}

struct Face {
    unet: FaceUnet,
    w2v: Wav2Vec2Model,
    diffusion: DiffusionConfig,
    sampler: Sampler,
    noise: NoiseConfig,
    /// Added to the model output (vertex models); zeros otherwise.
    template: Vec<f32>,
}

struct Head {
    unet: HeadUnet,
    diffusion: DiffusionConfig,
    sampler: Sampler,
    /// The bundle's choice of loop for the head ([`bundle::HeadSampler`]).
    loop_kind: bundle::HeadSampler,
    /// [`Bundle::head_context_pull`]: kept frames that continue an earlier window are scaled by
    /// `1 − pull` (standardised) in the guidance.
    pull: f32,
    noise: NoiseConfig,
    mean: [f32; 3],
    std: [f32; 3],
}

/// A loaded face (+ head) model ready to fill windows.
pub struct Holistic {
    face: Face,
    head: Option<Head>,
    face_layout: Layout,
    layout: Arc<Layout>,
    opts: SynthOptions,
    multiple: usize,
    min_window: usize,
    stream_window: usize,
    dev: Device,
}

fn diffusion_of(m: &ModelManifest, what: &str) -> Result<(DiffusionConfig, NoiseConfig)> {
    let d = m
        .diffusion
        .clone()
        .ok_or_else(|| Error::Config(format!("the {what} manifest has no diffusion section")))?;
    let noise = m
        .noise
        .clone()
        .unwrap_or(NoiseConfig::Gaussian { std: 1.0 });
    Ok((d, noise))
}

/// A style (identity class) the face model has and a guidance in [`bundle::GUIDANCE_RANGE`].
fn check_style(unet: &FaceUnet, identity: usize, guidance: f64) -> Result<()> {
    let styles = unet.config().num_identity_classes;
    if identity >= styles.max(1) {
        return Err(Error::InvalidInput(format!(
            "identity {identity} is outside the model's {styles} styles (0..{})",
            styles.saturating_sub(1)
        )));
    }
    if !bundle::GUIDANCE_RANGE.contains(&guidance) {
        return Err(Error::InvalidInput(format!(
            "guidance {guidance} is outside the accepted {}..={}",
            bundle::GUIDANCE_RANGE.start(),
            bundle::GUIDANCE_RANGE.end()
        )));
    }
    Ok(())
}

impl Holistic {
    /// Loads `holistic.json` and the models it names.
    pub fn load(bundle_path: &Path, opts: SynthOptions) -> Result<Self> {
        let b = Bundle::read(bundle_path)?;
        let dev = Device::Cpu;
        let face_path = Bundle::resolve(bundle_path, &b.face);
        let (fm, weights, model) = load_manifest(&face_path, &dev)?;
        let LoadedModel::Face(unet) = model else {
            return Err(Error::Config(format!(
                "{} is not a face model",
                face_path.display()
            )));
        };
        let w2v_cfg = Wav2Vec2Config::from_hf_json(Bundle::resolve(bundle_path, &b.audio_encoder))?;
        let w2v = unet.load_audio_encoder(&weights, &w2v_cfg, &dev)?;
        let out = unet.config().out_channel;
        if b.face_layout.len() != out {
            return Err(Error::Config(format!(
                "face_layout has {} channels but the face model outputs {out}",
                b.face_layout.len()
            )));
        }
        if b.identity >= unet.config().num_identity_classes.max(1) {
            return Err(Error::Config(format!(
                "default identity {} is outside the model's {} classes",
                b.identity,
                unet.config().num_identity_classes
            )));
        }
        let template = match &b.face_template {
            None => vec![0.0; out],
            Some(p) => {
                let p = Bundle::resolve(bundle_path, p);
                let t = crate::models::manifest::read_tensors(&p)?;
                let t = t.get("template").ok_or_else(|| Error::MissingTensor {
                    name: format!("template (in {})", p.display()),
                })?;
                let v = t.flatten_all()?.to_vec1::<f32>()?;
                if v.len() != out {
                    return Err(Error::TensorShape {
                        name: "template".into(),
                        expected: vec![out],
                        found: t.dims().to_vec(),
                    });
                }
                v
            }
        };
        let (face_diffusion, noise) = diffusion_of(&fm, "face")?;
        let sampler = Sampler::new(&face_diffusion, &opts.sampling)?;
        let mut multiple = 1usize << unet.config().levels();
        // Every level's time axis must also be long enough for the padding.
        let mut min_window = multiple * unet.config().padding_type.min_frames();

        let head = match &b.head {
            None => None,
            Some(hp) => {
                let hp = Bundle::resolve(bundle_path, hp);
                let (hm, _, model) = load_manifest(&hp, &dev)?;
                let LoadedModel::Head(hu) = model else {
                    return Err(Error::Config(format!(
                        "{} is not a head model",
                        hp.display()
                    )));
                };
                if hu.config().out_channel != 3 || hu.config().ch != unet.config().ch {
                    return Err(Error::Config(format!(
                        "the head model must output 3 pose values from {}-channel audio features (the face model's); it outputs {} from {}",
                        unet.config().ch,
                        hu.config().out_channel,
                        hu.config().ch
                    )));
                }
                multiple = multiple.max(1 << hu.config().levels());
                min_window = min_window
                    .max((1 << hu.config().levels()) * hu.config().padding_type.min_frames());
                let (diffusion, noise) = diffusion_of(&hm, "head")?;
                Some(Head {
                    unet: *hu,
                    sampler: Sampler::new(
                        &diffusion,
                        &b.head_sampler
                            .sampling(&opts.sampling, diffusion.diffusion_steps),
                    )?,
                    loop_kind: b.head_sampler,
                    pull: b.head_context_pull.unwrap_or(0.0),
                    diffusion,
                    noise,
                    mean: b.head_mean.unwrap_or(bundle::HDTF_HEAD_MEAN),
                    std: b.head_std.unwrap_or(bundle::HDTF_HEAD_STD),
                })
            }
        };
        let mut groups = b.face_layout.groups().to_vec();
        let with_head = head.is_some() && opts.head;
        if with_head {
            if b.face_layout.contains(GroupKind::Neck) {
                return Err(Error::Config(
                    "face_layout already has a neck group; the head model writes it".into(),
                ));
            }
            groups.push(Group::Neck);
        }
        let layout = Arc::new(
            Layout::new(groups).map_err(|e| Error::Config(format!("output layout: {e}")))?,
        );
        let mut opts = opts;
        check_style(&unet, opts.identity, opts.guidance)?;
        opts.head = with_head;
        Ok(Self {
            face: Face {
                unet: *unet,
                w2v,
                diffusion: face_diffusion,
                sampler,
                noise,
                template,
            },
            head: head.filter(|_| with_head),
            face_layout: b.face_layout,
            layout,
            opts,
            multiple,
            min_window: min_window.div_ceil(multiple) * multiple,
            stream_window: b.stream_window.unwrap_or(0).div_ceil(multiple) * multiple,
            dev,
        })
    }

    /// The layout of every frame this model produces (face groups, then `neck` with a head model).
    pub fn layout(&self) -> Arc<Layout> {
        self.layout.clone()
    }

    pub(crate) fn options(&self) -> &SynthOptions {
        &self.opts
    }

    /// Window lengths must be multiples of this (2^levels of the deeper U-Net).
    pub fn frame_multiple(&self) -> usize {
        self.multiple
    }

    /// Shortest window the models accept (a multiple of [`Self::frame_multiple`]).
    pub fn min_window(&self) -> usize {
        self.min_window
    }

    /// The bundle's `stream_window` rounded up to [`Self::frame_multiple`]; 0 when it has none.
    pub fn stream_window(&self) -> usize {
        self.stream_window
    }

    pub(crate) fn wav2vec2(&self) -> &Wav2Vec2Model {
        &self.face.w2v
    }

    /// The audio encoder ([`Wav2Vec2Model::use_bf16`]) and the face model's motion projections
    /// ([`FaceUnet::use_bf16_projections`]) in bfloat16 on AMX tiles; false where the CPU or OS
    /// has no AMX (everything stays f32).
    pub fn use_bf16(&mut self) -> bool {
        self.face.w2v.use_bf16() && self.face.unet.use_bf16_projections()
    }

    /// Channels of the denoisers' audio features.
    pub fn feature_dim(&self) -> usize {
        self.face.unet.config().ch
    }

    /// Changes the speaking style, guidance and seed without loading the model again (what
    /// [`Holistic::load`] takes in [`SynthOptions`]); out-of-range values are refused as there,
    /// and nothing changes then.
    pub fn set_style(&mut self, identity: usize, guidance: f64, seed: u64) -> Result<()> {
        check_style(&self.face.unet, identity, guidance)?;
        self.opts.identity = identity;
        self.opts.guidance = guidance;
        self.opts.seed = seed;
        Ok(())
    }

    /// Changes the sampler (adaptation: fewer steps). Both models get the same schedule.
    pub fn set_sampling(&mut self, sampling: Sampling) -> Result<()> {
        let face = Sampler::new(&self.face.diffusion, &sampling)?;
        let head = match &self.head {
            Some(h) => Some(Sampler::new(
                &h.diffusion,
                &h.loop_kind.sampling(&sampling, h.diffusion.diffusion_steps),
            )?),
            None => None,
        };
        self.face.sampler = face;
        if let (Some(h), Some(s)) = (self.head.as_mut(), head) {
            h.sampler = s;
        }
        self.opts.sampling = sampling;
        Ok(())
    }

    /// Denoiser audio features `(1, frames, ch)` for 30 fps Wav2Vec2 hidden states `(1, frames, hidden)`.
    pub fn map_audio(&self, hidden: &Tensor) -> Result<Tensor> {
        self.face.unet.map_audio(hidden)
    }

    /// Whole-clip features the authors' way: processor normalisation over the clip, CNN, linear
    /// interpolation to `frames` (align_corners), projection, encoder, feature map.
    pub fn clip_features(&self, audio16k: &[f32], frames: usize) -> Result<Tensor> {
        self.clip_features_normalised(&crate::models::wav2vec2::normalize_audio(audio16k)?, frames)
    }

    /// As [`Self::clip_features`] for audio already normalised.
    pub fn clip_features_normalised(&self, x: &[f32], frames: usize) -> Result<Tensor> {
        let t = Tensor::from_vec(x.to_vec(), (1, x.len()), &self.dev)?;
        self.face.unet.encode_audio(&self.face.w2v, &t, frames)
    }

    /// Fills one window of `frames` frames (a multiple of [`Self::frame_multiple`]).
    ///
    /// `feat`: `(1, frames, ch)` audio features. `reference`: `frames × layout.len()` values, read
    /// only where a mask is set: `face_known[j]` keeps frame j's face channels (the face model
    /// in-paints them), `head_known[j]` keeps its neck pose (SGDiff guidance). `head_context[j]`
    /// marks kept poses that continue an earlier window (a stream's or a long render's): the
    /// guidance draws those toward the mean pose by the bundle's `head_context_pull`, which keeps
    /// a stream from drifting; a user's keyframes guide as they are. `seed` fixes this window's
    /// noise. Returns `frames × layout.len()` values; kept values come back exactly.
    #[allow(clippy::too_many_arguments)]
    pub fn sample_window(
        &self,
        feat: &Tensor,
        reference: &[f32],
        face_known: &[bool],
        head_known: &[bool],
        head_context: &[bool],
        seed: u64,
        progress: Option<&mut dyn FnMut(usize, usize)>,
    ) -> Result<Vec<f32>> {
        let frames = face_known.len();
        let ch = self.layout.len();
        if frames == 0 || !frames.is_multiple_of(self.multiple) {
            return Err(Error::InvalidInput(format!(
                "a window of {frames} frames is not a positive multiple of {}",
                self.multiple
            )));
        }
        if head_known.len() != frames
            || head_context.len() != frames
            || reference.len() != frames * ch
        {
            return Err(Error::InvalidInput(format!(
                "window of {frames} frames: {} head flags, {} head context flags and {} reference values given (need {frames}, {frames} and {})",
                head_known.len(),
                head_context.len(),
                reference.len(),
                frames * ch
            )));
        }
        if let Some(i) = reference.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "reference value {} (frame {}, channel {}) is {}",
                i,
                i / ch,
                self.layout.channel_names()[i % ch],
                reference[i]
            )));
        }
        let fc = self.face_layout.len();
        let row = |j: usize| &reference[j * ch..(j + 1) * ch];

        // Face, in displacement space (output − template).
        let one_hot = {
            let n = self.face.unet.config().num_identity_classes;
            let mut v = vec![0f32; n];
            if n > 0 {
                v[self.opts.identity] = 1.0;
            }
            Tensor::from_vec(v, (1, n), &self.dev)?
        };
        let inpaint = if face_known.iter().any(|&k| k) {
            let mut m = vec![0f32; frames * fc];
            for j in (0..frames).filter(|&j| face_known[j]) {
                for c in 0..fc {
                    m[j * fc + c] = row(j)[c] - self.face.template[c];
                }
            }
            Some(FaceInpaint::frames(
                face_known,
                &Tensor::from_vec(m, (1, frames, fc), &self.dev)?,
            )?)
        } else {
            None
        };
        let unet = &self.face.unet;
        let s = self.opts.guidance;
        let mut face_noise = self.face.noise.build(seed)?;
        let face = self.face.sampler.sample_face(
            |x, t| {
                if (s - 1.0).abs() < f64::EPSILON {
                    unet.forward(x, &[t], feat, &one_hot)
                } else {
                    unet.forward_guided(x, t, feat, &one_hot, s)
                }
            },
            &[1, frames, fc],
            inpaint.as_ref(),
            face_noise.as_mut(),
            &self.dev,
            progress,
        )?;
        let face = face.flatten_all()?.to_vec1::<f32>()?;

        let neck = self.layout.range(GroupKind::Neck);
        let head = match (&self.head, &neck) {
            (Some(h), Some(neck)) => {
                let guide = if head_known.iter().any(|&k| k) {
                    let mut clean = vec![0f32; frames * 3];
                    for j in (0..frames).filter(|&j| head_known[j]) {
                        let keep = if head_context[j] { 1.0 - h.pull } else { 1.0 };
                        for a in 0..3 {
                            clean[j * 3 + a] =
                                keep * (row(j)[neck.start + a] - h.mean[a]) / h.std[a];
                        }
                    }
                    Some(HeadGuide::frames(
                        head_known,
                        &Tensor::from_vec(clean, (1, frames, 3), &self.dev)?,
                    )?)
                } else {
                    None
                };
                let mut noise = h.noise.build(seed ^ 0x5eed_4ead)?;
                let pose = h.sampler.sample_head(
                    |x, t| h.unet.forward(x, &[t], feat, None),
                    &[1, frames, 3],
                    guide.as_ref(),
                    noise.as_mut(),
                    &self.dev,
                    None,
                )?;
                Some((h, neck.clone(), pose.flatten_all()?.to_vec1::<f32>()?))
            }
            _ => None,
        };

        let mut out = vec![0f32; frames * ch];
        for j in 0..frames {
            let o = &mut out[j * ch..(j + 1) * ch];
            for c in 0..fc {
                // Kept values exactly; the sampler reproduces them only up to rounding.
                o[c] = if face_known[j] {
                    row(j)[c]
                } else {
                    face[j * fc + c] + self.face.template[c]
                };
            }
            if let Some((h, neck, p)) = &head {
                for a in 0..3 {
                    o[neck.start + a] = if head_known[j] {
                        row(j)[neck.start + a]
                    } else {
                        p[j * 3 + a] * h.std[a] + h.mean[a]
                    };
                }
            }
        }
        Ok(out)
    }
}
