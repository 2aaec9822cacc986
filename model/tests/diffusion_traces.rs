//! The 13 ten-step sampling traces of the official code: every loop step recomputed from the
//! recorded x_t (≤ 1e-5) and every full loop replayed from the recorded noise (≤ 1e-4).

mod common;
use common::{data, load, max_abs};

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use facecast_model::diffusion::{FaceInpaint, HeadGuide, RecordedNoise, Sampler, Sampling};
use facecast_model::models::face_unet::FaceUnet;
use facecast_model::models::head_unet::HeadUnet;
use facecast_model::models::manifest::{
    diffusion_from_args, face_config_from_args, head_config_from_args,
};
use facecast_model::models::unet_blocks::WeightMap;
use serde_json::Value;

const STEP_TOL: f32 = 1e-5;
const REPLAY_TOL: f32 = 1e-4;

/// The safetensors header metadata (candle's loader does not expose it).
fn metadata(path: &Path) -> HashMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    serde_json::from_value(header["__metadata__"].clone()).unwrap()
}

fn idx(t: &Tensor, k: usize) -> Tensor {
    t.get(k).unwrap()
}

fn sampler_for(meta: &HashMap<String, String>) -> Sampler {
    let d: Value = serde_json::from_str(&meta["diffusion"]).unwrap();
    let (mut cfg, _) = diffusion_from_args(d["file"].as_str().unwrap(), &d).unwrap();
    cfg.clip_denoised &= meta["clip_denoised"] == "true";
    Sampler::new(&cfg, &Sampling::Full).unwrap()
}

struct Errors(Vec<(String, f32)>);

impl Errors {
    fn check(&mut self, what: &str, got: &Tensor, want: &Tensor, tol: f32) {
        let e = max_abs(got, want);
        assert!(e <= tol, "{what}: max abs error {e} > {tol}");
        match self.0.iter_mut().find(|(n, _)| n == what) {
            Some((_, w)) => *w = w.max(e),
            None => self.0.push((what.to_string(), e)),
        }
    }

    fn print(&self, name: &str) {
        let s: Vec<String> = self.0.iter().map(|(n, e)| format!("{n}={e:.2e}")).collect();
        println!("{name}: {}", s.join(" "));
    }
}

fn face_trace(name: &str) {
    let dev = Device::Cpu;
    let path = data(&format!("traces/{name}.safetensors"));
    let meta = metadata(&path);
    let tr = load(&format!("traces/{name}.safetensors"));
    let tag = meta["model"]
        .trim_start_matches("face/")
        .trim_end_matches(".weights.safetensors");
    let w = WeightMap::new(load(&meta["model"]));
    let all: Value =
        serde_json::from_str(&std::fs::read_to_string(data("face/config.json")).unwrap()).unwrap();
    let audio_dim = w.shape("audio_feature_map.weight").unwrap()[1];
    let model = FaceUnet::load(
        &face_config_from_args(&all[tag], audio_dim).unwrap(),
        &w,
        &dev,
    )
    .unwrap();
    let inp = load(&meta["inputs"]);
    let scale: f64 = meta["guidance_scale"].parse().unwrap();
    let sampler = sampler_for(&meta);
    let feat = &tr["audio_feat"];
    let one_hot = &inp["one_hot"];
    let inpaint = (meta["edit"] == "true")
        .then(|| FaceInpaint::new(&tr["inpainting_mask"], &tr["inpainted_motion"]).unwrap());
    let ts = tr["steps.t"].to_vec1::<i64>().unwrap();
    let mut errs = Errors(Vec::new());
    let lv = tr["steps.log_variance"].to_vec1::<f32>().unwrap();
    assert_eq!(sampler.num_steps(), ts.len());
    for (k, &t) in ts.iter().enumerate() {
        let i = sampler.num_steps() - 1 - k;
        assert_eq!(sampler.coefs(i).unwrap().model_t as i64, t);
        let x_t = idx(&tr["steps.x_t"], k);
        let (c, u, g) = model
            .forward_cfg(&x_t, t as usize, feat, one_hot, scale)
            .unwrap();
        errs.check("model_cond", &c, &idx(&tr["steps.model_cond"], k), STEP_TOL);
        errs.check(
            "model_uncond",
            &u,
            &idx(&tr["steps.model_uncond"], k),
            STEP_TOL,
        );
        errs.check(
            "model_x0_cfg",
            &g,
            &idx(&tr["steps.model_x0_cfg"], k),
            STEP_TOL,
        );
        let st = sampler
            .face_step(i, &x_t, &g, inpaint.as_ref(), &idx(&tr["noise.steps"], k))
            .unwrap();
        errs.check(
            "pred_xstart",
            &st.pred_xstart,
            &idx(&tr["steps.pred_xstart"], k),
            STEP_TOL,
        );
        errs.check("mean", &st.mean, &idx(&tr["steps.mean"], k), STEP_TOL);
        errs.check("sample", &st.sample, &idx(&tr["steps.sample"], k), STEP_TOL);
        // The sampling fast paths: guided x0 mixed before the output projection, fused step.
        let g2 = model
            .forward_guided(&x_t, t as usize, feat, one_hot, scale)
            .unwrap();
        errs.check(
            "forward_guided",
            &g2,
            &idx(&tr["steps.model_x0_cfg"], k),
            STEP_TOL,
        );
        let next = sampler
            .face_next(i, &x_t, &g, inpaint.as_ref(), &idx(&tr["noise.steps"], k))
            .unwrap();
        assert_eq!(
            next.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            st.sample.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            "{name} step {k}: face_next differs from face_step"
        );
        assert!(
            (st.log_variance - lv[k]).abs() <= 1e-6,
            "log_variance step {k}"
        );
    }
    // Full replay from the recorded noise only.
    let mut noise = vec![tr["noise.x_T"].clone()];
    noise.extend((0..ts.len()).map(|k| idx(&tr["noise.steps"], k)));
    let mut noise = RecordedNoise::new(noise);
    let shape = tr["noise.x_T"].dims().to_vec();
    let out = sampler
        .sample_face(
            |x, t| model.forward_guided(x, t, feat, one_hot, scale),
            &shape,
            inpaint.as_ref(),
            &mut noise,
            &dev,
            None,
        )
        .unwrap();
    assert_eq!(noise.remaining(), 0, "all recorded noise consumed");
    errs.check("replay final.sample", &out, &tr["final.sample"], REPLAY_TOL);
    let plus = out
        .broadcast_add(&inp["template"].unsqueeze(1).unwrap())
        .unwrap();
    errs.check(
        "replay +template",
        &plus,
        &tr["final.sample_plus_template"],
        REPLAY_TOL,
    );
    errs.print(name);
}

fn head_trace(name: &str) {
    let dev = Device::Cpu;
    let path = data(&format!("traces/{name}.safetensors"));
    let meta = metadata(&path);
    let tr = load(&format!("traces/{name}.safetensors"));
    let tag = meta["model"]
        .trim_start_matches("head/")
        .trim_end_matches(".weights.safetensors");
    let w = WeightMap::new(load(&meta["model"]));
    let all: Value =
        serde_json::from_str(&std::fs::read_to_string(data("head/config.json")).unwrap()).unwrap();
    let model = HeadUnet::load(&head_config_from_args(&all[tag]).unwrap(), &w, &dev).unwrap();
    let sampler = sampler_for(&meta);
    let feat = &tr["audio_feat"];
    let guide = (meta["guided"] == "true")
        .then(|| HeadGuide::new(&tr["inpainting_mask"], &tr["inpainted_motion"]).unwrap());
    let ts = tr["steps.t"].to_vec1::<i64>().unwrap();
    let lv = tr["steps.log_variance"].to_vec1::<f32>().unwrap();
    let mut errs = Errors(Vec::new());
    let x0_in = sampler
        .head_initial(&tr["noise.x_T"], guide.as_ref())
        .unwrap();
    errs.check("x_in[0]", &x0_in, &idx(&tr["steps.x_in"], 0), 0.0);
    for (k, &t) in ts.iter().enumerate() {
        let i = sampler.num_steps() - 1 - k;
        assert_eq!(sampler.coefs(i).unwrap().model_t as i64, t);
        let x_in = idx(&tr["steps.x_in"], k);
        let out = model.forward(&x_in, &[t as usize], feat, None).unwrap();
        errs.check("model_out", &out, &idx(&tr["steps.model_out"], k), STEP_TOL);
        let st = sampler
            .head_step(i, &x_in, &out, guide.as_ref(), &idx(&tr["noise.steps"], k))
            .unwrap();
        errs.check(
            "pred_xstart",
            &st.pred_xstart,
            &idx(&tr["steps.pred_xstart"], k),
            STEP_TOL,
        );
        errs.check("mean", &st.mean, &idx(&tr["steps.mean"], k), STEP_TOL);
        errs.check(
            "sample_no_ip",
            &st.sample_no_ip,
            &idx(&tr["steps.sample_no_ip"], k),
            STEP_TOL,
        );
        errs.check(
            "x_t_next",
            &st.x_t_next,
            &idx(&tr["steps.x_t_next"], k),
            STEP_TOL,
        );
        assert!(
            (st.log_variance - lv[k]).abs() <= 1e-6,
            "log_variance step {k}"
        );
    }
    let mut noise = vec![tr["noise.x_T"].clone()];
    noise.extend((0..ts.len()).map(|k| idx(&tr["noise.steps"], k)));
    let mut noise = RecordedNoise::new(noise);
    let shape = tr["noise.x_T"].dims().to_vec();
    let out = sampler
        .sample_head(
            |x, t| model.forward(x, &[t], feat, None),
            &shape,
            guide.as_ref(),
            &mut noise,
            &dev,
            None,
        )
        .unwrap();
    assert_eq!(noise.remaining(), 0, "all recorded noise consumed");
    errs.check("replay final.sample", &out, &tr["final.sample"], REPLAY_TOL);
    errs.print(name);
}

#[test]
fn trace_face_cfg_m1() {
    face_trace("face_cfg_m1");
}
#[test]
fn trace_face_cfg_m12() {
    face_trace("face_cfg_m12");
}
#[test]
fn trace_face_edit_m1() {
    face_trace("face_edit_m1");
}
#[test]
fn trace_face_edit_m12() {
    face_trace("face_edit_m12");
}
#[test]
fn trace_head_gen_clamp_m111() {
    head_trace("head_gen_clamp_m111");
}
#[test]
fn trace_head_gen_clamp_m124() {
    head_trace("head_gen_clamp_m124");
}
#[test]
fn trace_head_gen_noclamp_m111() {
    head_trace("head_gen_noclamp_m111");
}
#[test]
fn trace_head_gen_noclamp_m124() {
    head_trace("head_gen_noclamp_m124");
}
#[test]
fn trace_head_kf_clamp_m111() {
    head_trace("head_kf_clamp_m111");
}
#[test]
fn trace_head_kf_clamp_m124() {
    head_trace("head_kf_clamp_m124");
}
#[test]
fn trace_head_kf_noclamp_m111() {
    head_trace("head_kf_noclamp_m111");
}
#[test]
fn trace_head_kf_noclamp_m124() {
    head_trace("head_kf_noclamp_m124");
}
#[test]
fn trace_head_kf_clamp_fixedlarge_m124() {
    head_trace("head_kf_clamp_fixedlarge_m124");
}

#[test]
fn all_13_traces_are_covered() {
    let mut names: Vec<String> = std::fs::read_dir(data("traces"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 13, "{names:?}");
    let src = include_str!("diffusion_traces.rs");
    for n in names {
        let stem = n.trim_end_matches(".safetensors");
        assert!(
            src.contains(&format!("fn trace_{stem}()")),
            "no test for {stem}"
        );
    }
}
