//! The plugin's log lines, rate-limited: a host that loads many instances (a validator makes
//! hundreds) or a setting that fails on every reload would otherwise flood the host's log. A cause
//! is logged the first time it happens in the process, then again at its 10th, 100th, 1000th …
//! occurrence, with the count. Messages that differ only in their numbers are one cause.
//!
//! Never called from `process`: it takes a lock.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use nice_plug::prelude::{nice_error, nice_log, nice_warn};

/// How bad it is, as the host's log shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
    Error,
}

/// Occurrences per cause, in this process.
fn counts() -> &'static Mutex<HashMap<String, u64>> {
    static COUNTS: OnceLock<Mutex<HashMap<String, u64>>> = OnceLock::new();
    COUNTS.get_or_init(Default::default)
}

/// The cause of a message: its text with every number taken out.
fn cause(message: &str) -> String {
    message.chars().filter(|c| !c.is_ascii_digit()).collect()
}

/// Counts `message`'s cause; returns the line to log now, if any.
fn count(message: &str) -> Option<String> {
    let n = {
        let mut counts = match counts().lock() {
            Ok(c) => c,
            Err(p) => p.into_inner(),
        };
        let n = counts.entry(cause(message)).or_insert(0);
        *n += 1;
        *n
    };
    match n {
        1 => Some(message.to_string()),
        n if is_power_of_ten(n) => Some(format!("{message} ({n} times so far)")),
        _ => None,
    }
}

fn is_power_of_ten(mut n: u64) -> bool {
    while n >= 10 && n.is_multiple_of(10) {
        n /= 10;
    }
    n == 1
}

/// Logs `message` at `level`, rate-limited by its cause.
pub fn log(level: Level, message: &str) {
    if let Some(line) = count(message) {
        match level {
            Level::Info => nice_log!("{line}"),
            Level::Warn => nice_warn!("{line}"),
            Level::Error => nice_error!("{line}"),
        }
    }
}

pub fn info(message: &str) {
    log(Level::Info, message)
}

pub fn warn(message: &str) {
    log(Level::Warn, message)
}

pub fn error(message: &str) {
    log(Level::Error, message)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_is_logged_once_then_at_powers_of_ten_with_its_count() {
        let logged: Vec<(u64, String)> = (1..=1000u64)
            .filter_map(|i| {
                count(&format!("test-cause: model loaded ({} steps)", i % 7)).map(|l| (i, l))
            })
            .collect();
        let at: Vec<u64> = logged.iter().map(|(i, _)| *i).collect();
        assert_eq!(at, [1, 10, 100, 1000]);
        assert_eq!(logged[0].1, "test-cause: model loaded (1 steps)");
        assert_eq!(
            logged[3].1,
            "test-cause: model loaded (6 steps) (1000 times so far)"
        );
        // Another cause has its own count.
        assert!(count("test-cause: another").is_some());
        assert!(count("test-cause: another").is_none());
    }
}
