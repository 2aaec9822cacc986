//! One phoneme inventory for both synthesizers: the 39 ARPAbet phonemes of CMUdict plus silence.
//! espeak-ng reports its own mnemonics (`tS`, `@L`, `aI@`), festival the `radio` set (`ch`, `el`,
//! `ay`); both map here, and the synthesizer's own name is kept next to the mapped one.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

macro_rules! phonemes {
    ($($name:ident),* $(,)?) => {
        /// ARPAbet phonemes (CMUdict's 39) and `SIL` for pauses.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[allow(clippy::upper_case_acronyms)]
        pub enum Phoneme { $($name),* }

        impl Phoneme {
            pub const ALL: &'static [Phoneme] = &[$(Phoneme::$name),*];

            pub fn name(self) -> &'static str {
                match self { $(Phoneme::$name => stringify!($name)),* }
            }
        }
    };
}

phonemes!(
    SIL, AA, AE, AH, AO, AW, AY, B, CH, D, DH, EH, ER, EY, F, G, HH, IH, IY, JH, K, L, M, N, NG,
    OW, OY, P, R, S, SH, T, TH, UH, UW, V, W, Y, Z, ZH,
);

impl Phoneme {
    pub fn is_bilabial(self) -> bool {
        matches!(self, Phoneme::P | Phoneme::B | Phoneme::M)
    }

    pub fn is_vowel(self) -> bool {
        use Phoneme::*;
        matches!(
            self,
            AA | AE | AH | AO | AW | AY | EH | ER | EY | IH | IY | OW | OY | UH | UW
        )
    }
}

/// A phoneme with its exact interval in the clip, as the synthesizer reported it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub phoneme: Phoneme,
    /// The synthesizer's own name for it (`tS`, `pau`, ...).
    pub source: String,
    /// Start and end in seconds from the start of the clip.
    pub start: f64,
    pub end: f64,
}

/// What a synthesizer symbol means for the timeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Symbol {
    Phone(Phoneme),
    /// A zero-width modifier (espeak's `;` palatalisation mark): belongs to the phoneme before it.
    Modifier,
}

/// espeak-ng's English phoneme mnemonics (phsource/ph_english*), as its phoneme events name them.
pub fn from_espeak(name: &str) -> Result<Symbol> {
    use Phoneme::*;
    // Exact names first; then the same name with espeak's allophone marks (digits, `#`, `-`, `[`,
    // `:`) stripped from the end, so e.g. `i@3` and `t#` resolve without a line each.
    let mut key = name;
    loop {
        let p = match key {
            ";" => return Ok(Symbol::Modifier),
            "_" | "_:" | "_!" | "_^_" | "" => SIL,
            "p" => P,
            "b" => B,
            "m" => M,
            "t" | "?" => T,
            "d" => D,
            "k" => K,
            "g" => G,
            "f" => F,
            "v" => V,
            "T" => TH,
            "D" => DH,
            "s" => S,
            "z" => Z,
            "S" => SH,
            "Z" => ZH,
            "tS" => CH,
            "dZ" => JH,
            "h" | "x" => HH,
            "n" => N,
            "N" => NG,
            "l" | "@L" | "L" => L,
            "r" | "*" | "R" => R,
            "j" => Y,
            "w" | "W" => W,
            "@" | "V" | "@5" | "a2" => AH,
            "3" | "3:" | "VR" | "@r" | "3r" => ER,
            "a" | "aa" => AE,
            "A:" | "A@" | "A" | "0" | "ar" => AA,
            "O:" | "O@" | "O" | "o@" | "o" => AO,
            "OI" | "oI" => OY,
            "oU" | "o:" | "@U" => OW,
            "aI" | "aI@" | "aI@3" => AY,
            "aU" | "aU@" => AW,
            "e" | "E" | "e@" => EH,
            "eI" => EY,
            "i" | "i:" | "i@" => IY,
            "I" | "IR" | "I@" => IH,
            "U" | "U@" => UH,
            "u:" | "u" | "U:" => UW,
            _ => {
                let trimmed = key.trim_end_matches(|c: char| {
                    c.is_ascii_digit() || matches!(c, '#' | '-' | '[' | ':' | ';' | '!' | '~')
                });
                if trimmed.len() < key.len() && !trimmed.is_empty() {
                    key = trimmed;
                    continue;
                }
                bail!("espeak-ng phoneme `{name}` has no ARPAbet mapping (add it to corpus/phonemes.rs)")
            }
        };
        return Ok(Symbol::Phone(p));
    }
}

/// festival's `radio` phone set (used by kal_diphone, ked_diphone and cmu_us_slt_arctic_hts).
pub fn from_festival(name: &str) -> Result<Phoneme> {
    use Phoneme::*;
    Ok(match name {
        "pau" | "h#" | "brth" | "#" | "sil" => SIL,
        "aa" => AA,
        "ae" => AE,
        "ah" | "ax" => AH,
        "ao" => AO,
        "aw" => AW,
        "ay" => AY,
        "b" => B,
        "ch" => CH,
        "d" | "dx" => D,
        "dh" => DH,
        "eh" => EH,
        "er" | "axr" => ER,
        "ey" => EY,
        "f" => F,
        "g" => G,
        "hh" | "hv" => HH,
        "ih" | "ix" => IH,
        "iy" => IY,
        "jh" => JH,
        "k" => K,
        "l" | "el" => L,
        "m" | "em" => M,
        "n" | "en" | "nx" => N,
        "ng" => NG,
        "ow" => OW,
        "oy" => OY,
        "p" => P,
        "r" => R,
        "s" => S,
        "sh" => SH,
        "t" => T,
        "th" => TH,
        "uh" => UH,
        "uw" => UW,
        "v" => V,
        "w" => W,
        "y" => Y,
        "z" => Z,
        "zh" => ZH,
        _ => bail!("festival phone `{name}` has no ARPAbet mapping (add it to corpus/phonemes.rs)"),
    })
}

/// Checks a timeline: starts at 0, contiguous, non-decreasing, finite.
pub fn check_timeline(segments: &[Segment]) -> Result<()> {
    let Some(first) = segments.first() else {
        bail!("no phonemes");
    };
    if first.start != 0.0 {
        bail!("first phoneme starts at {} s, not 0", first.start);
    }
    for (i, s) in segments.iter().enumerate() {
        if !(s.start.is_finite() && s.end.is_finite()) || s.end < s.start {
            bail!(
                "phoneme {i} `{}` has interval {}..{}",
                s.source,
                s.start,
                s.end
            );
        }
        if i > 0 && (segments[i - 1].end - s.start).abs() > 1e-9 {
            bail!("gap before phoneme {i} `{}`", s.source);
        }
    }
    Ok(())
}

/// Merges adjacent pauses and drops zero-length phones, keeping the timeline contiguous.
pub fn tidy(segments: Vec<Segment>) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::with_capacity(segments.len());
    for s in segments {
        if s.end <= s.start {
            continue;
        }
        if let Some(last) = out.last_mut() {
            if last.phoneme == Phoneme::SIL && s.phoneme == Phoneme::SIL {
                last.end = s.end;
                continue;
            }
        }
        out.push(s);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn espeak_names_map_including_allophone_marks() {
        assert_eq!(from_espeak("tS").unwrap(), Symbol::Phone(Phoneme::CH));
        assert_eq!(from_espeak("@L").unwrap(), Symbol::Phone(Phoneme::L));
        assert_eq!(from_espeak("t#").unwrap(), Symbol::Phone(Phoneme::T));
        assert_eq!(from_espeak("i@3").unwrap(), Symbol::Phone(Phoneme::IY));
        assert_eq!(from_espeak("aI2").unwrap(), Symbol::Phone(Phoneme::AY));
        assert_eq!(from_espeak("n-").unwrap(), Symbol::Phone(Phoneme::N));
        assert_eq!(from_espeak("_:").unwrap(), Symbol::Phone(Phoneme::SIL));
        assert_eq!(from_espeak(";").unwrap(), Symbol::Modifier);
        let err = from_espeak("qq").unwrap_err().to_string();
        assert!(err.contains("`qq`"), "{err}");
    }

    #[test]
    fn every_arpabet_phoneme_is_reachable_from_both_synthesizers() {
        let espeak = [
            "_", "A:", "a", "V", "O:", "aU", "aI", "b", "tS", "d", "D", "E", "3:", "eI", "f", "g",
            "h", "I", "i:", "dZ", "k", "l", "m", "n", "N", "oU", "OI", "p", "r", "s", "S", "t",
            "T", "U", "u:", "v", "w", "j", "z", "Z",
        ];
        let mut seen: Vec<Phoneme> = espeak
            .iter()
            .map(|n| match from_espeak(n).unwrap() {
                Symbol::Phone(p) => p,
                Symbol::Modifier => panic!("{n} is not a modifier"),
            })
            .collect();
        seen.sort();
        seen.dedup();
        assert_eq!(seen, Phoneme::ALL);
        let radio = [
            "pau", "aa", "ae", "ah", "ao", "aw", "ay", "b", "ch", "d", "dh", "eh", "er", "ey", "f",
            "g", "hh", "ih", "iy", "jh", "k", "l", "m", "n", "ng", "ow", "oy", "p", "r", "s", "sh",
            "t", "th", "uh", "uw", "v", "w", "y", "z", "zh",
        ];
        let mut seen: Vec<Phoneme> = radio.iter().map(|n| from_festival(n).unwrap()).collect();
        seen.sort();
        seen.dedup();
        assert_eq!(seen, Phoneme::ALL);
        assert!(from_festival("xx").is_err());
    }

    #[test]
    fn tidy_merges_pauses_and_checks_contiguity() {
        let seg = |p, a, b| Segment {
            phoneme: p,
            source: String::new(),
            start: a,
            end: b,
        };
        let t = tidy(vec![
            seg(Phoneme::SIL, 0.0, 0.1),
            seg(Phoneme::SIL, 0.1, 0.2),
            seg(Phoneme::P, 0.2, 0.2),
            seg(Phoneme::AA, 0.2, 0.4),
        ]);
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].end, 0.2);
        check_timeline(&t).unwrap();
        let mut gap = t.clone();
        gap[1].start = 0.25;
        assert!(check_timeline(&gap).is_err());
    }
}
