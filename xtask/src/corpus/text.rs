//! Sentences: phonetically rich templates (every English phoneme, many p/b/m) whose slots are
//! filled with words from a word list (Debian `wamerican`), so no two sentences are alike but
//! each keeps a natural sentence shape and prosody.

use std::path::Path;

use anyhow::{bail, Context, Result};

use super::rng::Rng;

/// Default word list (Debian package `wamerican`).
pub const DEFAULT_WORDS: &str = "/usr/share/dict/american-english";

/// Templates. `{n}` is any word, `{ing}`, `{ed}`, `{ly}` words with that ending, `{s}` a plural-
/// looking word. Fixed words are chosen for coverage: bilabials everywhere, and every phoneme
/// (ZH in "measure", "azure", "beige"; OY in "boy", "noise"; TH/DH; NG; CH/JH; UH in "book").
pub const TEMPLATES: &[&str] = &[
    "Bob bought a big blue {n} and a bamboo {n}.",
    "Please pass the {n} to my mother, Pam.",
    "Maybe the {n} will bump into the {n} by the pump.",
    "My brother might be {ing} in the pub by the bay.",
    "The {n} was {ed} before the boat moved up the bay.",
    "Why would you {n} the {n} while she was {ing}?",
    "Judge Jim measured the {n} with a beige ruler.",
    "Think of the {n} that they brought through the thick mist.",
    "Young singers were {ing} along the {n} in the spring.",
    "How loud the {n} sounds outside the brown house!",
    "Joy, oil and the noisy {n} annoyed the boy.",
    "The hurt bird heard a {n} early on Thursday.",
    "Put the book on the {n}, then push the wooden chair.",
    "Each cheap {n} matched the azure jacket perfectly.",
    "Ben and Mabel, pick up the {s} by nine.",
    "A plump puppy {ed} the {n} behind the barn.",
    "The vivid {n} moved over the five valleys.",
    "She usually keeps her {s} in a pleasant beige box.",
    "Thank you for the {n}, but I prefer the {n}.",
    "We were {ly} waiting by the white wall at noon.",
    "Do you remember the {n} from the summer of the big storm?",
    "Pam made a map of the {n} and the boomerang.",
    "Mum, bring me both {s} and the {n}, please.",
    "Oh, the yellow {n} rolled over the old road.",
    "That thing on the {n} is neither mine nor theirs.",
    "Good people rarely {n} the {n} in the morning.",
    "Is the {n} about to burst, or maybe to bubble?",
    "Boom! The {n} broke the blue bowl in a moment.",
    "Every evening, Amy plays the {n} on the porch.",
    "Seven zebras chose the {n} over the measure of gold.",
    "Put my {n} back by the pool, Bobby.",
    "Few new {s} grew near the ruined tower.",
    "Maybe a {n} could help him with the big job.",
    "The {n} is {ly} {ing} by the pebble beach.",
    "Bright {s} appear when the {n} fades away.",
    "Much of the {n} was {ed} by the jam factory.",
    "Peter's {n} bobbed up and down in the bubbling brook.",
    "Which {n} would you pick, the plump one or the thin one?",
];

/// A list of usable words: lower-case letters only, 3–10 long (drops names and possessives).
pub fn load_words(path: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "reading the word list {} (install the Debian package `wamerican`, or pass --words)",
            path.display()
        )
    })?;
    let words: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|w| (3..=10).contains(&w.len()) && w.bytes().all(|b| b.is_ascii_lowercase()))
        .map(str::to_string)
        .collect();
    if words.len() < 100 {
        bail!(
            "the word list {} has only {} usable words (lower-case, 3–10 letters); need 100",
            path.display(),
            words.len()
        );
    }
    Ok(words)
}

/// Word pools by slot kind.
pub struct Lexicon {
    any: Vec<String>,
    ing: Vec<String>,
    ed: Vec<String>,
    ly: Vec<String>,
    plural: Vec<String>,
}

impl Lexicon {
    pub fn new(words: Vec<String>) -> Lexicon {
        let pick = |suffix: &str| -> Vec<String> {
            words
                .iter()
                .filter(|w| w.len() > suffix.len() + 2 && w.ends_with(suffix))
                .cloned()
                .collect()
        };
        let ing = pick("ing");
        let ed = pick("ed");
        let ly = pick("ly");
        let plural: Vec<String> = words
            .iter()
            .filter(|w| w.ends_with('s') && !w.ends_with("ss") && w.len() > 4)
            .cloned()
            .collect();
        Lexicon {
            any: words,
            ing,
            ed,
            ly,
            plural,
        }
    }

    fn word(&self, kind: &str, rng: &mut Rng) -> Option<&str> {
        let pool = match kind {
            "ing" if !self.ing.is_empty() => &self.ing,
            "ed" if !self.ed.is_empty() => &self.ed,
            "ly" if !self.ly.is_empty() => &self.ly,
            "s" if !self.plural.is_empty() => &self.plural,
            _ => &self.any,
        };
        rng.choose(pool).map(String::as_str)
    }
}

/// Fills `template`'s slots.
pub fn fill(template: &str, lex: &Lexicon, rng: &mut Rng) -> String {
    let mut out = String::with_capacity(template.len() + 32);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            out.push_str(&rest[open..]);
            return out;
        };
        let kind = &rest[open + 1..open + close];
        out.push_str(lex.word(kind, rng).unwrap_or("thing"));
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

/// `count` distinct sentences: templates in rotation (shuffled), every fifth one a free word
/// sequence with two phrases, for prosody that no template has.
pub fn sentences(count: usize, lex: &Lexicon, rng: &mut Rng) -> Vec<String> {
    let mut order: Vec<usize> = (0..TEMPLATES.len()).collect();
    rng.shuffle(&mut order);
    let mut out: Vec<String> = Vec::with_capacity(count);
    let mut i = 0usize;
    let mut tries = 0usize;
    while out.len() < count && tries < count * 20 {
        tries += 1;
        let s = if i % 5 == 4 {
            let n1 = 2 + rng.below(3);
            let n2 = 2 + rng.below(4);
            let words = |n: usize, rng: &mut Rng| -> Vec<String> {
                (0..n)
                    .map(|_| lex.word("", rng).unwrap_or("thing").to_string())
                    .collect()
            };
            let a = words(n1, rng).join(" ");
            let b = words(n2, rng).join(" ");
            let mut s = format!("{a}, {b}.");
            if let Some(first) = s.get_mut(0..1) {
                first.make_ascii_uppercase();
            }
            s
        } else {
            fill(TEMPLATES[order[i % order.len()]], lex, rng)
        };
        i += 1;
        if !out.contains(&s) {
            out.push(s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lex() -> Lexicon {
        let words = [
            "apple", "running", "jumped", "quickly", "tables", "garden", "walking", "opened",
            "slowly", "stones", "river", "mountain",
        ];
        Lexicon::new(words.iter().map(|s| s.to_string()).collect())
    }

    #[test]
    fn templates_fill_slots_by_kind() {
        let mut rng = Rng::new(1);
        let s = fill("A {ing} {ed} {ly} {s} {n}.", &lex(), &mut rng);
        let w: Vec<&str> = s.trim_end_matches('.').split(' ').collect();
        assert!(
            w[1].ends_with("ing") && w[2].ends_with("ed") && w[3].ends_with("ly"),
            "{s}"
        );
        assert!(w[4].ends_with('s'));
        assert!(!s.contains('{'));
    }

    #[test]
    fn sentences_are_distinct_and_only_speakable_characters() {
        let mut rng = Rng::new(2);
        let s = sentences(60, &lex(), &mut rng);
        assert_eq!(s.len(), 60);
        let mut d = s.clone();
        d.sort();
        d.dedup();
        assert_eq!(d.len(), 60);
        for x in &s {
            assert!(
                x.chars()
                    .all(|c| c.is_ascii_alphabetic() || " ,.?!'".contains(c)),
                "{x}"
            );
        }
    }

    #[test]
    fn templates_are_bilabial_rich() {
        // At least one p, b or m word in nearly every template (the closure check needs many).
        let rich = TEMPLATES
            .iter()
            .filter(|t| t.to_lowercase().chars().any(|c| "pbm".contains(c)))
            .count();
        assert!(
            rich * 10 >= TEMPLATES.len() * 9,
            "{rich}/{}",
            TEMPLATES.len()
        );
        for t in TEMPLATES {
            assert_eq!(t.matches('{').count(), t.matches('}').count(), "{t}");
        }
    }

    #[test]
    fn short_word_lists_are_rejected() {
        let dir = std::env::temp_dir().join(format!("facecast-words-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("w.txt");
        std::fs::write(&p, "cat\ndog\nBob\n").unwrap();
        let err = load_words(&p).unwrap_err().to_string();
        assert!(err.contains("only 2 usable words"), "{err}");
        assert!(load_words(&dir.join("missing")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
