//! Phonemes → visemes → ARKit mouth and jaw weights, the way procedural rigs do it (JALI; Cohen &
//! Massaro's coarticulation model): every phoneme pulls each articulator group towards its
//! viseme target with a dominance that peaks over the phoneme and decays around it, and the
//! weights are the dominance-weighted mean of the targets. Lip-free consonants (t, k, n, ...) have
//! low lip dominance, so the lips take the shape of the vowels around them; rounded phonemes
//! spread their rounding far ahead (anticipatory rounding). Bilabials (p, b, m) then get an
//! explicit closure on the frames they cover, because no blend may leave them open.

use super::phonemes::{Phoneme, Segment};
use super::styles::Style;
use facecast_protocol::clock::FPS;

/// Articulator channels blended by dominance.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ch {
    Jaw,
    Funnel,
    Pucker,
    Stretch,
    Smile,
    RollLower,
    RollUpper,
    UpperUp,
    LowerDown,
    ShrugUpper,
    Tongue,
    Press,
}
const NCH: usize = 12;

/// Dominance groups: one phoneme may dominate the lips' rounding but not the jaw, and so on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Group {
    Jaw,
    Round,
    Spread,
    Lips,
    Tongue,
}

fn group(c: Ch) -> Group {
    match c {
        Ch::Jaw => Group::Jaw,
        Ch::Funnel | Ch::Pucker => Group::Round,
        Ch::Stretch | Ch::Smile => Group::Spread,
        Ch::RollLower
        | Ch::RollUpper
        | Ch::UpperUp
        | Ch::LowerDown
        | Ch::ShrugUpper
        | Ch::Press => Group::Lips,
        Ch::Tongue => Group::Tongue,
    }
}

const CHANNELS: [Ch; NCH] = [
    Ch::Jaw,
    Ch::Funnel,
    Ch::Pucker,
    Ch::Stretch,
    Ch::Smile,
    Ch::RollLower,
    Ch::RollUpper,
    Ch::UpperUp,
    Ch::LowerDown,
    Ch::ShrugUpper,
    Ch::Tongue,
    Ch::Press,
];

/// Visemes: phonemes that look alike on the face.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Viseme {
    Rest,
    Bilabial,
    Labiodental,
    Dental,
    Alveolar,
    Sibilant,
    Postalveolar,
    Velar,
    Rhotic,
    Glide,
    Palatal,
    Glottal,
    Open,
    Front,
    Mid,
    Neutral,
    Back,
    Rounded,
    Close,
    RColoured,
    NearClose,
    NearRounded,
}

/// The viseme(s) of a phoneme; diphthongs glide between two.
pub fn visemes(p: Phoneme) -> (Viseme, Option<Viseme>) {
    use Phoneme::*;
    use Viseme as V;
    let one = |v| (v, None);
    match p {
        SIL => one(V::Rest),
        P | B | M => one(V::Bilabial),
        F | V => one(V::Labiodental),
        TH | DH => one(V::Dental),
        T | D | N | L => one(V::Alveolar),
        S | Z => one(V::Sibilant),
        SH | ZH | CH | JH => one(V::Postalveolar),
        K | G | NG => one(V::Velar),
        R => one(V::Rhotic),
        W => one(V::Glide),
        Y => one(V::Palatal),
        HH => one(V::Glottal),
        AA => one(V::Open),
        AE => one(V::Front),
        EH => one(V::Mid),
        AH => one(V::Neutral),
        AO => one(V::Back),
        UW => one(V::Rounded),
        IY => one(V::Close),
        ER => one(V::RColoured),
        IH => one(V::NearClose),
        UH => one(V::NearRounded),
        AW => (V::Open, Some(V::NearRounded)),
        AY => (V::Open, Some(V::NearClose)),
        EY => (V::Mid, Some(V::NearClose)),
        OW => (V::Back, Some(V::NearRounded)),
        OY => (V::Back, Some(V::NearClose)),
    }
}

/// The viseme's target pose, by channel.
fn target(v: Viseme) -> [f64; NCH] {
    use Viseme as V;
    let mut t = [0.0; NCH];
    let mut set = |c: Ch, x: f64| t[c as usize] = x;
    match v {
        V::Rest => set(Ch::Jaw, 0.02),
        V::Bilabial => {
            set(Ch::Jaw, 0.06);
            set(Ch::RollLower, 0.10);
            set(Ch::RollUpper, 0.05);
            set(Ch::Press, 0.4);
        }
        V::Labiodental => {
            set(Ch::Jaw, 0.10);
            set(Ch::RollLower, 0.50);
            set(Ch::UpperUp, 0.20);
            set(Ch::ShrugUpper, 0.10);
        }
        V::Dental => {
            set(Ch::Jaw, 0.16);
            set(Ch::Tongue, 0.35);
            set(Ch::LowerDown, 0.12);
        }
        V::Alveolar => {
            set(Ch::Jaw, 0.14);
            set(Ch::LowerDown, 0.08);
            set(Ch::UpperUp, 0.05);
        }
        V::Sibilant => {
            set(Ch::Jaw, 0.06);
            set(Ch::Stretch, 0.22);
            set(Ch::UpperUp, 0.22);
            set(Ch::LowerDown, 0.20);
            set(Ch::Smile, 0.08);
        }
        V::Postalveolar => {
            set(Ch::Jaw, 0.10);
            set(Ch::Funnel, 0.55);
            set(Ch::Pucker, 0.25);
            set(Ch::UpperUp, 0.25);
            set(Ch::LowerDown, 0.25);
        }
        V::Velar => {
            set(Ch::Jaw, 0.18);
            set(Ch::LowerDown, 0.06);
        }
        V::Rhotic => {
            set(Ch::Jaw, 0.12);
            set(Ch::Pucker, 0.35);
            set(Ch::Funnel, 0.25);
        }
        V::Glide => {
            set(Ch::Jaw, 0.08);
            set(Ch::Pucker, 0.85);
            set(Ch::Funnel, 0.30);
        }
        V::Palatal => {
            set(Ch::Jaw, 0.10);
            set(Ch::Stretch, 0.25);
            set(Ch::Smile, 0.12);
        }
        V::Glottal => set(Ch::Jaw, 0.20),
        V::Open => {
            set(Ch::Jaw, 0.62);
            set(Ch::LowerDown, 0.30);
            set(Ch::UpperUp, 0.10);
        }
        V::Front => {
            set(Ch::Jaw, 0.48);
            set(Ch::Stretch, 0.30);
            set(Ch::UpperUp, 0.25);
            set(Ch::LowerDown, 0.30);
            set(Ch::Smile, 0.10);
        }
        V::Mid => {
            set(Ch::Jaw, 0.38);
            set(Ch::Stretch, 0.20);
            set(Ch::LowerDown, 0.20);
            set(Ch::UpperUp, 0.10);
        }
        V::Neutral => {
            set(Ch::Jaw, 0.32);
            set(Ch::LowerDown, 0.15);
        }
        V::Back => {
            set(Ch::Jaw, 0.48);
            set(Ch::Funnel, 0.45);
            set(Ch::Pucker, 0.15);
            set(Ch::LowerDown, 0.10);
        }
        V::Rounded => {
            set(Ch::Jaw, 0.14);
            set(Ch::Pucker, 0.85);
            set(Ch::Funnel, 0.35);
        }
        V::Close => {
            set(Ch::Jaw, 0.14);
            set(Ch::Stretch, 0.45);
            set(Ch::Smile, 0.22);
            set(Ch::UpperUp, 0.10);
        }
        V::RColoured => {
            set(Ch::Jaw, 0.24);
            set(Ch::Funnel, 0.30);
            set(Ch::Pucker, 0.30);
        }
        V::NearClose => {
            set(Ch::Jaw, 0.24);
            set(Ch::Stretch, 0.30);
            set(Ch::Smile, 0.10);
        }
        V::NearRounded => {
            set(Ch::Jaw, 0.22);
            set(Ch::Pucker, 0.45);
            set(Ch::Funnel, 0.30);
        }
    }
    t
}

fn is_rounded(v: Viseme) -> bool {
    matches!(
        v,
        Viseme::Postalveolar
            | Viseme::Rhotic
            | Viseme::Glide
            | Viseme::Back
            | Viseme::Rounded
            | Viseme::RColoured
            | Viseme::NearRounded
    )
}

fn is_vowel(v: Viseme) -> bool {
    matches!(
        v,
        Viseme::Open
            | Viseme::Front
            | Viseme::Mid
            | Viseme::Neutral
            | Viseme::Back
            | Viseme::Rounded
            | Viseme::Close
            | Viseme::RColoured
            | Viseme::NearClose
            | Viseme::NearRounded
    )
}

/// Dominance magnitude of viseme `v` over group `g`.
fn alpha(v: Viseme, g: Group) -> f64 {
    use Group as G;
    use Viseme as V;
    match v {
        V::Rest => 0.7,
        V::Bilabial => match g {
            G::Lips => 3.0,
            G::Jaw => 1.0,
            G::Tongue => 0.5,
            _ => 0.3,
        },
        V::Labiodental => match g {
            G::Lips => 3.0,
            G::Jaw => 0.8,
            _ => 0.3,
        },
        V::Dental => match g {
            G::Tongue => 3.0,
            G::Jaw => 0.7,
            G::Lips => 0.5,
            _ => 0.2,
        },
        V::Alveolar | V::Velar => match g {
            G::Jaw => 0.55,
            G::Tongue => 1.0,
            G::Lips => 0.3,
            _ => 0.1,
        },
        V::Sibilant => match g {
            G::Jaw => 1.2,
            G::Spread => 0.6,
            G::Lips => 0.8,
            G::Tongue => 1.0,
            G::Round => 0.2,
        },
        V::Postalveolar => match g {
            G::Round => 1.5,
            G::Lips => 1.2,
            G::Jaw => 0.9,
            _ => 0.5,
        },
        V::Rhotic => match g {
            G::Round => 1.2,
            G::Jaw => 0.6,
            _ => 0.4,
        },
        V::Glide => match g {
            G::Round => 2.0,
            G::Spread => 1.0,
            G::Jaw => 0.7,
            _ => 0.8,
        },
        V::Palatal => match g {
            G::Spread => 1.0,
            G::Jaw => 0.6,
            _ => 0.5,
        },
        V::Glottal => 0.05,
        _ => match g {
            G::Round if is_rounded(v) => 1.5,
            G::Round => 0.7,
            G::Tongue => 0.5,
            _ => 1.0,
        },
    }
}

/// Dominance widths (seconds) before and after the phoneme's core, for group `g`.
fn widths(v: Viseme, g: Group) -> (f64, f64) {
    if g == Group::Round && is_rounded(v) {
        (0.16, 0.08) // anticipatory rounding: lips round well before the rounded sound
    } else if is_vowel(v) {
        (0.07, 0.07)
    } else if v == Viseme::Rest {
        (0.06, 0.06)
    } else {
        (0.045, 0.045)
    }
}

/// One dominance-bearing unit: a phoneme, or half of a diphthong.
#[derive(Clone, Debug)]
struct Unit {
    start: f64,
    end: f64,
    viseme: Viseme,
    /// Dominance scale: short pauses inside a phrase barely pull the mouth to rest.
    weight: f64,
}

fn units(segments: &[Segment]) -> Vec<Unit> {
    let mut out = Vec::with_capacity(segments.len() + 8);
    let last = segments.len().saturating_sub(1);
    for (i, s) in segments.iter().enumerate() {
        // Before the first and after the last word the face is at rest, however short the pause.
        let weight = if s.phoneme == Phoneme::SIL && (i == 0 || i == last) {
            1.0
        } else if s.phoneme == Phoneme::SIL {
            // A pause pulls the mouth shut only as it gets long (0 at 40 ms, full at 200 ms).
            ((s.end - s.start - 0.04) / 0.16).clamp(0.05, 1.0)
        } else {
            1.0
        };
        match visemes(s.phoneme) {
            (v, None) => out.push(Unit {
                start: s.start,
                end: s.end,
                viseme: v,
                weight,
            }),
            (a, Some(b)) => {
                let mid = s.start + 0.5 * (s.end - s.start);
                out.push(Unit {
                    start: s.start,
                    end: mid,
                    viseme: a,
                    weight,
                });
                out.push(Unit {
                    start: mid,
                    end: s.end,
                    viseme: b,
                    weight,
                });
            }
        }
    }
    out
}

/// Mouth and jaw weights of one frame, by ARKit name (left/right resolved).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mouth {
    pub jaw_open: f64,
    pub mouth_close: f64,
    pub funnel: f64,
    pub pucker: f64,
    pub smile: [f64; 2],
    pub frown: [f64; 2],
    pub stretch: [f64; 2],
    pub roll_lower: f64,
    pub roll_upper: f64,
    pub shrug_upper: f64,
    pub press: [f64; 2],
    pub lower_down: [f64; 2],
    pub upper_up: [f64; 2],
    pub cheek_squint: [f64; 2],
    pub tongue_out: f64,
}

/// Lip gap of a frame: how far apart the lips are, in blendshape units. The jaw opens the lips
/// unless mouthClose seals them against it; raising the upper lip or lowering the lower lip
/// opens them further. A frame has closed lips when this is below [`CLOSED_GAP`].
pub fn lip_gap(m: &Mouth) -> f64 {
    (m.jaw_open - m.mouth_close).max(0.0)
        + 0.5 * (m.lower_down[0] + m.lower_down[1]) / 2.0
        + 0.5 * (m.upper_up[0] + m.upper_up[1]) / 2.0
}

/// Lip gap below which lips count as closed.
pub const CLOSED_GAP: f64 = 0.02;

/// Per-clip random variation of one speaker's articulation.
#[derive(Clone, Debug)]
pub struct Variation {
    /// Multiplies openness and rounding (around 1).
    pub openness: f64,
    pub rounding: f64,
    /// Multiplies all dominance widths (around 1).
    pub tempo: f64,
}

/// Mouth weights at each frame k (time k / 30 s) of a clip with `frames` frames.
pub fn animate(segments: &[Segment], style: &Style, var: &Variation, frames: usize) -> Vec<Mouth> {
    let units = units(segments);
    let width_scale = var.tempo / style.sharpness;
    let mut out = Vec::with_capacity(frames);
    for k in 0..frames {
        let t = k as f64 / f64::from(FPS);
        let mut num = [0.0f64; NCH];
        let mut den = [0.0f64; NCH];
        // Only units within reach matter (dominance < e^-8 beyond 0.5 s).
        for u in units
            .iter()
            .filter(|u| u.end > t - 0.6 && u.start < t + 0.6)
        {
            let dur = u.end - u.start;
            let centre = u.start + 0.5 * dur;
            let plateau = 0.3 * dur;
            let tau = t - centre;
            let dist = (tau.abs() - plateau).max(0.0);
            let tgt = target(u.viseme);
            for c in CHANNELS {
                let g = group(c);
                let (before, after) = widths(u.viseme, g);
                let w = if tau < 0.0 { before } else { after } * width_scale;
                let d = u.weight * alpha(u.viseme, g) * (-(dist / w).powf(1.5)).exp();
                num[c as usize] += d * tgt[c as usize];
                den[c as usize] += d;
            }
        }
        let v = |c: Ch| {
            if den[c as usize] > 1e-12 {
                num[c as usize] / den[c as usize]
            } else {
                0.0
            }
        };
        let open = style.openness * var.openness;
        let round = style.rounding * var.rounding;
        let a = style.asymmetry;
        let lr = |x: f64| {
            [
                (x * (1.0 + a)).clamp(0.0, 1.0),
                (x * (1.0 - a)).clamp(0.0, 1.0),
            ]
        };
        let smile = (v(Ch::Smile) + style.smile_bias).max(0.0);
        let frown = (-style.smile_bias).max(0.0);
        out.push(Mouth {
            jaw_open: (v(Ch::Jaw) * open).clamp(0.0, 1.0),
            mouth_close: 0.0,
            funnel: (v(Ch::Funnel) * round).clamp(0.0, 1.0),
            pucker: (v(Ch::Pucker) * round).clamp(0.0, 1.0),
            smile: lr(smile),
            frown: lr(frown),
            stretch: lr(v(Ch::Stretch) * (1.0 + 0.5 * style.smile_bias)),
            roll_lower: v(Ch::RollLower).clamp(0.0, 1.0),
            roll_upper: v(Ch::RollUpper).clamp(0.0, 1.0),
            shrug_upper: v(Ch::ShrugUpper).clamp(0.0, 1.0),
            press: lr(v(Ch::Press)),
            lower_down: lr(v(Ch::LowerDown) * open.sqrt()),
            upper_up: lr(v(Ch::UpperUp) * open.sqrt()),
            cheek_squint: lr(0.5 * smile),
            tongue_out: v(Ch::Tongue).clamp(0.0, 1.0),
        });
    }
    close_bilabials(&mut out, segments, style, width_scale);
    out
}

/// Closure of the lips at frame time `t` from the bilabial segments: 1 on frames inside a p/b/m,
/// easing off within a few tens of milliseconds around it.
fn closure(t: f64, bilabials: &[(f64, f64)], width_scale: f64) -> f64 {
    // Bounded, so that even lazy speech opens the lips on a short vowel between two closures.
    let sigma = 0.022 * width_scale.clamp(0.7, 1.3);
    bilabials
        .iter()
        .map(|&(s, e)| {
            let d = if t < s {
                s - t
            } else if t > e {
                t - e
            } else {
                0.0
            };
            (-(d / sigma).powi(2)).exp()
        })
        .fold(0.0, f64::max)
}

fn close_bilabials(frames: &mut [Mouth], segments: &[Segment], style: &Style, width_scale: f64) {
    let bilabials: Vec<(f64, f64)> = segments
        .iter()
        .filter(|s| s.phoneme.is_bilabial())
        .map(|s| (s.start, s.end))
        .collect();
    if frames.is_empty() {
        return;
    }
    let mut c: Vec<f64> = (0..frames.len())
        .map(|k| closure(k as f64 / f64::from(FPS), &bilabials, width_scale))
        .collect();
    // A p/b/m shorter than a frame may hold no frame time: its nearest frame closes fully.
    for &(s, e) in &bilabials {
        let k = ((0.5 * (s + e)) * f64::from(FPS)).round() as usize;
        if let Some(x) = c.get_mut(k.min(frames.len() - 1)) {
            *x = 1.0;
        }
    }
    for (m, &w) in frames.iter_mut().zip(&c) {
        if w <= 1e-6 {
            continue;
        }
        let mix = |a: f64, b: f64| a + w * (b - a);
        m.jaw_open = mix(m.jaw_open, m.jaw_open.min(style.bilabial_jaw));
        // The seal: mouthClose cancels the jaw's opening of the lips exactly when fully closed.
        m.mouth_close = w * m.jaw_open;
        for side in 0..2 {
            m.press[side] = mix(m.press[side], m.press[side].max(style.press));
            m.lower_down[side] = mix(m.lower_down[side], 0.0);
            m.upper_up[side] = mix(m.upper_up[side], 0.0);
            m.stretch[side] = mix(m.stretch[side], 0.5 * m.stretch[side]);
        }
        m.funnel = mix(m.funnel, 0.3 * m.funnel);
        m.pucker = mix(m.pucker, 0.8 * m.pucker);
        m.tongue_out = mix(m.tongue_out, 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corpus::styles;

    fn seg(p: Phoneme, a: f64, b: f64) -> Segment {
        Segment {
            phoneme: p,
            source: String::new(),
            start: a,
            end: b,
        }
    }

    fn var() -> Variation {
        Variation {
            openness: 1.0,
            rounding: 1.0,
            tempo: 1.0,
        }
    }

    /// "pause, ma, pause": the m frames are closed, the a frames open.
    fn ma() -> Vec<Segment> {
        vec![
            seg(Phoneme::SIL, 0.0, 0.3),
            seg(Phoneme::M, 0.3, 0.38),
            seg(Phoneme::AA, 0.38, 0.6),
            seg(Phoneme::P, 0.6, 0.62), // shorter than a frame interval
            seg(Phoneme::IY, 0.62, 0.8),
            seg(Phoneme::SIL, 0.8, 1.2),
        ]
    }

    #[test]
    fn bilabials_close_the_lips_and_vowels_open_them() {
        for style in styles::all() {
            let m = animate(&ma(), &style, &var(), 36);
            for k in [10, 11] {
                assert!(lip_gap(&m[k]) < CLOSED_GAP, "{} m frame {k}", style.name);
                assert!(m[k].jaw_open <= style.bilabial_jaw + 1e-9);
                assert!(m[k].press[0] >= style.press - 1e-9);
            }
            // The 20 ms p holds no frame time; its nearest frame (0.61 s → 18) is closed.
            assert!(lip_gap(&m[18]) < CLOSED_GAP, "{} p", style.name);
            assert!(
                lip_gap(&m[15]) > 0.15,
                "{} aa gap {}",
                style.name,
                lip_gap(&m[15])
            );
            assert!(
                m[15].jaw_open > 0.4 * style.openness,
                "{} aa jaw {}",
                style.name,
                m[15].jaw_open
            );
        }
    }

    #[test]
    fn rounding_is_anticipated_and_consonants_take_vowel_shape() {
        // "s t uw": rounding rises during s and t, before the vowel starts.
        let s = vec![
            seg(Phoneme::SIL, 0.0, 0.2),
            seg(Phoneme::S, 0.2, 0.32),
            seg(Phoneme::T, 0.32, 0.4),
            seg(Phoneme::UW, 0.4, 0.65),
            seg(Phoneme::SIL, 0.65, 1.0),
        ];
        let style = &styles::all()[0];
        let m = animate(&s, style, &var(), 30);
        let t_frame = 11; // 0.367 s, inside t
        assert!(m[t_frame].pucker > 0.3, "pucker in t {}", m[t_frame].pucker);
        // Same t before an unrounded vowel: no rounding.
        let mut s2 = s.clone();
        s2[3].phoneme = Phoneme::IY;
        let m2 = animate(&s2, style, &var(), 30);
        assert!(m2[t_frame].pucker < 0.05, "{}", m2[t_frame].pucker);
        assert!(m2[t_frame].stretch[0] > m[t_frame].stretch[0]);
    }

    #[test]
    fn styles_change_the_motion() {
        let all = styles::all();
        let base = animate(&ma(), &all[0], &var(), 36);
        for s in &all[1..] {
            let m = animate(&ma(), s, &var(), 36);
            let diff: f64 = m
                .iter()
                .zip(&base)
                .map(|(a, b)| {
                    (a.jaw_open - b.jaw_open).abs()
                        + (a.smile[0] - b.smile[0]).abs()
                        + (a.pucker - b.pucker).abs()
                        + (a.frown[0] - b.frown[0]).abs()
                })
                .sum();
            assert!(diff > 0.3, "style {} barely differs ({diff})", s.name);
        }
        let wide = animate(&ma(), &all[1], &var(), 36);
        assert!(wide[15].jaw_open > base[15].jaw_open * 1.3);
        // Crisp speech moves in steeper steps than lazy speech (relative to its own range).
        let steep = |m: &[Mouth]| {
            let max = m.iter().map(|f| f.jaw_open).fold(0.0, f64::max);
            m.windows(2)
                .map(|w| (w[1].jaw_open - w[0].jaw_open).abs())
                .fold(0.0, f64::max)
                / max
        };
        let sharp = animate(&ma(), &all[4], &var(), 36);
        let lazy = animate(&ma(), &all[6], &var(), 36);
        assert!(
            steep(&sharp) > 1.2 * steep(&lazy),
            "{} vs {}",
            steep(&sharp),
            steep(&lazy)
        );
    }

    #[test]
    fn weights_stay_in_range() {
        for style in styles::all() {
            for m in animate(&ma(), &style, &var(), 36) {
                for x in [m.jaw_open, m.mouth_close, m.funnel, m.pucker, m.tongue_out]
                    .into_iter()
                    .chain(m.smile)
                    .chain(m.press)
                    .chain(m.stretch)
                {
                    assert!((0.0..=1.0).contains(&x), "{} {x}", style.name);
                }
                assert!(m.mouth_close <= m.jaw_open + 1e-12);
            }
        }
    }
}
