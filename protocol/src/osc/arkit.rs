//! The `arkit` profile: `<ns>/arkit (f×52)` in canonical order, or `<ns>/arkit/<name> (f)` once
//! per shape.

use rosc::{OscMessage, OscType};

use super::config::ArkitMode;
use super::names::ResolvedNames;
use super::packet::{exact_floats, floats};
use crate::arkit::{ARKIT_COUNT, ARKIT_NAMES};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::{Group, GroupKind};

pub(crate) fn encode(
    frame: &Frame,
    ns: &str,
    mode: ArkitMode,
    names: &ResolvedNames,
) -> Result<Vec<OscMessage>> {
    let w = frame.group(GroupKind::Arkit).ok_or_else(|| Error::Encode {
        frame: frame.index(),
        message: "the arkit profile needs an arkit group in the layout".into(),
    })?;
    Ok(match mode {
        ArkitMode::Array => vec![OscMessage {
            addr: format!("{ns}/arkit"),
            args: w.iter().map(|v| OscType::Float(*v)).collect(),
        }],
        ArkitMode::PerShape => w
            .iter()
            .zip(&names.sent)
            .map(|(v, name)| OscMessage {
                addr: format!("{ns}/arkit/{name}"),
                args: vec![OscType::Float(*v)],
            })
            .collect(),
    })
}

pub(crate) fn decode(
    ns: &str,
    names: &ResolvedNames,
    messages: &[OscMessage],
) -> Result<(Vec<Group>, Vec<f32>)> {
    let mut values = [0f32; ARKIT_COUNT];
    let mut seen = [false; ARKIT_COUNT];
    let prefix = format!("{ns}/arkit");
    for m in messages {
        let rest = m
            .addr
            .strip_prefix(&prefix)
            .ok_or_else(|| Error::Malformed(format!("unknown address {}", m.addr)))?;
        if rest.is_empty() {
            if seen.iter().any(|s| *s) {
                return Err(Error::Malformed(format!("{} repeats shapes", m.addr)));
            }
            values.copy_from_slice(&exact_floats(m, ARKIT_COUNT)?);
            seen = [true; ARKIT_COUNT];
            continue;
        }
        let name = rest
            .strip_prefix('/')
            .ok_or_else(|| Error::Malformed(format!("unknown address {}", m.addr)))?;
        let i = names
            .index_of(name)
            .ok_or_else(|| Error::Malformed(format!("{}: unknown shape `{name}`", m.addr)))?;
        if seen[i] {
            return Err(Error::Malformed(format!(
                "{} appears twice in a frame",
                m.addr
            )));
        }
        let v = floats(m, 0)?;
        if v.len() != 1 {
            return Err(Error::Malformed(format!(
                "{}: expected 1 float, got {} arguments",
                m.addr,
                m.args.len()
            )));
        }
        values[i] = v[0];
        seen[i] = true;
    }
    if let Some(i) = seen.iter().position(|s| !s) {
        return Err(Error::Malformed(format!(
            "frame is missing shape `{}` ({} of {ARKIT_COUNT} received)",
            ARKIT_NAMES[i],
            seen.iter().filter(|s| **s).count()
        )));
    }
    Ok((vec![Group::Arkit], values.to_vec()))
}
