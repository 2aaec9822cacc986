//! `cargo xtask deps`: fails when a dependency edge that docs/ARCHITECTURE.md forbids appears.
//!
//! Each crate's graph is resolved on its own (`cargo tree -p CRATE`), as a build of that crate
//! alone resolves it, so a feature another workspace member turns on (the command line's `live`
//! capture) does not hide or fake an edge. Normal, build and dev dependencies all count: a test
//! that needs a forbidden crate is a sign that code sits in the wrong crate.

use std::collections::BTreeSet;
use std::process::Command;

use anyhow::{bail, Context, Result};

/// Crates that must never be reachable from a crate (by package name).
pub const FORBIDDEN: &[(&str, &[&str])] = &[
    (
        "facecast-protocol",
        &[
            "facecast-engine",
            "facecast-model",
            "facecast-train",
            "facecast",
            "facecast-plugin",
        ],
    ),
    (
        "facecast-engine",
        &[
            "facecast-model",
            "facecast-train",
            "facecast",
            "facecast-plugin",
            "candle-core",
            "candle-nn",
        ],
    ),
    (
        "facecast-model",
        &["facecast-train", "facecast", "facecast-plugin", "cpal"],
    ),
    ("facecast-train", &["facecast", "facecast-plugin", "cpal"]),
    ("facecast-plugin", &["facecast-train", "facecast", "cpal"]),
];

/// The package names in `cargo tree` output printed with `--prefix none --format {p}`
/// (`name vX.Y.Z (...)`, one a line, `(*)` marking repeats).
pub fn packages(tree: &str) -> BTreeSet<String> {
    tree.lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

/// The forbidden crates among `reachable` for `krate`.
pub fn violations<'a>(krate: &str, reachable: &BTreeSet<String>) -> Vec<&'a str> {
    FORBIDDEN
        .iter()
        .filter(|(k, _)| *k == krate)
        .flat_map(|(_, bad)| bad.iter().copied())
        .filter(|b| reachable.contains(*b))
        .collect()
}

/// Checks every rule; prints each crate's verdict.
pub fn run() -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut failed = Vec::new();
    for (krate, _) in FORBIDDEN {
        let out = Command::new(&cargo)
            .args(["tree", "--offline", "-p", krate, "-e", "normal,build,dev"])
            .args(["--prefix", "none", "--format", "{p}"])
            .output()
            .with_context(|| format!("running cargo tree -p {krate}"))?;
        if !out.status.success() {
            bail!(
                "cargo tree -p {krate} failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let reachable = packages(&String::from_utf8_lossy(&out.stdout));
        let bad = violations(krate, &reachable);
        if bad.is_empty() {
            println!("{krate}: ok ({} crates reachable)", reachable.len());
        } else {
            println!("{krate}: FORBIDDEN {}", bad.join(", "));
            failed.push(format!("{krate} → {}", bad.join(", ")));
        }
    }
    if !failed.is_empty() {
        bail!(
            "forbidden dependency edges (docs/ARCHITECTURE.md): {}",
            failed.join("; ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_forbidden_crate_anywhere_in_the_tree_is_reported() {
        let tree = "facecast-engine v0.1.0 (/w/engine)\nrtrb v0.4.1\ncandle-core v0.11.1\n\
                    facecast-protocol v0.1.0 (/w/protocol) (*)\n";
        let reachable = packages(tree);
        assert!(reachable.contains("rtrb"));
        assert_eq!(
            violations("facecast-engine", &reachable),
            vec!["candle-core"]
        );
        assert!(violations("facecast-model", &reachable).is_empty());
        assert!(violations("unknown-crate", &reachable).is_empty());
    }

    #[test]
    fn every_workspace_crate_but_the_leaves_has_rules() {
        let ruled: Vec<&str> = FORBIDDEN.iter().map(|(k, _)| *k).collect();
        for k in [
            "facecast-protocol",
            "facecast-engine",
            "facecast-model",
            "facecast-train",
            "facecast-plugin",
        ] {
            assert!(ruled.contains(&k), "{k}");
        }
    }
}
