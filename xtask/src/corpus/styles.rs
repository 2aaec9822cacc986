//! The eight synthetic speaking styles: the model's eight identity classes (3DiFACE's
//! `num_identity_classes = 8`). Each one is a consistent way of articulating — how wide the jaw
//! opens, a resting smile or pout, how crisp the transitions are — so the style one-hot has
//! something learnable to explain.

use serde::Serialize;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Style {
    pub id: usize,
    pub name: &'static str,
    /// Jaw and vertical lip opening gain.
    pub openness: f64,
    /// Constant added to mouthSmile (negative: mouthFrown).
    pub smile_bias: f64,
    /// Transition crispness: dominance widths are divided by it (higher = sharper, less blending).
    pub sharpness: f64,
    /// Lip rounding gain (pucker, funnel).
    pub rounding: f64,
    /// mouthPress strength on bilabial closures.
    pub press: f64,
    /// jawOpen held during bilabial closures (small: the lips close, the jaw stays nearly shut).
    pub bilabial_jaw: f64,
    /// Left/right imbalance: left channels × (1 + a), right × (1 − a).
    pub asymmetry: f64,
    /// Head motion amplitude relative to the corpus target (std 0.1 rad per axis).
    pub head_gain: f64,
    /// Brow raise on prosodic accents.
    pub brow_gain: f64,
}

macro_rules! style {
    ($id:expr, $name:expr, $open:expr, $smile:expr, $sharp:expr, $round:expr, $press:expr, $bjaw:expr, $asym:expr, $head:expr, $brow:expr) => {
        Style {
            id: $id,
            name: $name,
            openness: $open,
            smile_bias: $smile,
            sharpness: $sharp,
            rounding: $round,
            press: $press,
            bilabial_jaw: $bjaw,
            asymmetry: $asym,
            head_gain: $head,
            brow_gain: $brow,
        }
    };
}

/// Number of styles (identity classes).
pub const COUNT: usize = 8;

/// The eight styles. Head gains average 1.0, so the corpus head std stays near 0.1 rad.
pub fn all() -> [Style; COUNT] {
    [
        //     id name            open smile sharp round press bjaw  asym  head brow
        style!(0, "neutral", 1.00, 0.00, 1.00, 1.00, 0.40, 0.06, 0.00, 1.00, 0.6),
        style!(1, "wide", 1.45, 0.05, 1.10, 0.90, 0.35, 0.09, 0.00, 1.15, 0.9),
        style!(2, "mumbled", 0.60, 0.00, 0.70, 0.70, 0.25, 0.04, 0.05, 0.75, 0.3),
        style!(3, "smiling", 1.05, 0.35, 1.00, 0.60, 0.40, 0.06, 0.00, 1.05, 0.8),
        style!(4, "crisp", 1.15, 0.00, 1.70, 1.10, 0.75, 0.05, 0.00, 0.90, 0.5),
        style!(5, "pouty", 0.90, -0.20, 0.90, 1.55, 0.50, 0.05, 0.00, 0.85, 0.4),
        style!(6, "lazy", 0.80, 0.05, 0.55, 0.80, 0.30, 0.08, 0.10, 0.90, 0.3),
        style!(7, "lively", 1.25, 0.15, 1.30, 1.05, 0.45, 0.07, 0.25, 1.40, 1.2),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn styles_are_distinct_and_head_gain_averages_one() {
        let s = all();
        for (i, a) in s.iter().enumerate() {
            assert_eq!(a.id, i);
            for b in &s[i + 1..] {
                let d = (a.openness - b.openness).abs()
                    + (a.smile_bias - b.smile_bias).abs()
                    + (a.sharpness - b.sharpness).abs()
                    + (a.rounding - b.rounding).abs();
                assert!(d > 0.15, "{} and {} are too alike", a.name, b.name);
            }
        }
        let mean = s.iter().map(|x| x.head_gain).sum::<f64>() / COUNT as f64;
        assert!((mean - 1.0).abs() < 0.01, "{mean}");
    }
}
