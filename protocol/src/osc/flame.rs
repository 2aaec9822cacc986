//! The `flame` profile: one message per group of the frame's layout under a namespace.
//!
//! `<ns>/expression (f×n)`, `<ns>/global (f×3)`, `<ns>/neck (f×3)`, `<ns>/jaw (f×3)`,
//! `<ns>/eyes (f×6)`, `<ns>/arkit (f×52)`, `<ns>/vertices (i first)(f×3k)` (vertices are sent
//! in chunks that fit the datagram limit). Messages follow the layout's group order.

use rosc::{OscMessage, OscType};

use super::packet::{floats, message_size, type_tags};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::{Group, GroupKind};

/// Largest message that fits one datagram next to the header (`budget`), per group.
pub(crate) fn encode(frame: &Frame, ns: &str, budget: usize) -> Result<Vec<OscMessage>> {
    let mut out = Vec::new();
    for (group, values) in frame.groups() {
        let addr = format!("{ns}/{}", group.kind().name());
        match group {
            Group::Vertices { count } => {
                let per = vertices_per_chunk(&addr, budget).ok_or_else(|| Error::Encode {
                    frame: frame.index(),
                    message: format!("no vertex fits a {budget}-byte message"),
                })?;
                let mut first = 0;
                while first < count {
                    let n = per.min(count - first);
                    let mut args = Vec::with_capacity(1 + 3 * n);
                    args.push(OscType::Int(first as i32));
                    args.extend(
                        values[3 * first..3 * (first + n)]
                            .iter()
                            .map(|v| OscType::Float(*v)),
                    );
                    out.push(OscMessage {
                        addr: addr.clone(),
                        args,
                    });
                    first += n;
                }
            }
            _ => out.push(OscMessage {
                addr,
                args: values.iter().map(|v| OscType::Float(*v)).collect(),
            }),
        }
    }
    Ok(out)
}

fn vertices_per_chunk(addr: &str, budget: usize) -> Option<usize> {
    let size = |k: usize| {
        message_size(&OscMessage {
            addr: addr.to_string(),
            args: std::iter::once(OscType::Int(0))
                .chain(std::iter::repeat_n(OscType::Float(0.0), 3 * k))
                .collect(),
        })
    };
    // 12 bytes of data and 3 type tag bytes per vertex: start from the estimate, step down.
    let mut k = budget.saturating_sub(addr.len() + 16) * 4 / 51;
    while k > 0 && size(k) > budget {
        k -= 1;
    }
    (k > 0).then_some(k)
}

/// Rebuild groups and values from the messages of one frame (header removed).
pub(crate) fn decode(ns: &str, messages: &[OscMessage]) -> Result<(Vec<Group>, Vec<f32>)> {
    let mut order: Vec<GroupKind> = Vec::new();
    let mut data: Vec<Vec<f32>> = Vec::new();
    for m in messages {
        let name = m
            .addr
            .strip_prefix(ns)
            .and_then(|s| s.strip_prefix('/'))
            .ok_or_else(|| Error::Malformed(format!("{} is outside the namespace {ns}", m.addr)))?;
        let kind = GroupKind::from_name(name)
            .ok_or_else(|| Error::Malformed(format!("unknown address {}", m.addr)))?;
        let slot = order.iter().position(|k| *k == kind);
        if kind == GroupKind::Vertices {
            let first = match m.args.first() {
                Some(OscType::Int(i)) if *i >= 0 => *i as usize,
                _ => {
                    return Err(Error::Malformed(format!(
                        "{}: expected (i first)(f...), got {}",
                        m.addr,
                        type_tags(m)
                    )))
                }
            };
            let v = floats(m, 1)?;
            if v.is_empty() || v.len() % 3 != 0 {
                return Err(Error::Malformed(format!(
                    "{}: {} floats is not a positive multiple of 3",
                    m.addr,
                    v.len()
                )));
            }
            let i = match slot {
                Some(i) => i,
                None => {
                    order.push(kind);
                    data.push(Vec::new());
                    order.len() - 1
                }
            };
            if first * 3 != data[i].len() {
                return Err(Error::Malformed(format!(
                    "{}: chunk starts at vertex {first}, expected {}",
                    m.addr,
                    data[i].len() / 3
                )));
            }
            data[i].extend(v);
            continue;
        }
        if slot.is_some() {
            return Err(Error::Malformed(format!(
                "{} appears twice in a frame",
                m.addr
            )));
        }
        let v = floats(m, 0)?;
        let expected = match kind {
            GroupKind::Expression => None,
            other => Some(group_of(other, 0).len()),
        };
        if v.is_empty() || expected.is_some_and(|n| n != v.len()) {
            return Err(Error::Malformed(format!(
                "{}: expected {} floats, got {}",
                m.addr,
                expected.map_or("at least 1".to_string(), |n| n.to_string()),
                v.len()
            )));
        }
        order.push(kind);
        data.push(v);
    }
    let groups = order
        .iter()
        .zip(&data)
        .map(|(k, d)| match k {
            GroupKind::Vertices => group_of(*k, d.len() / 3),
            _ => group_of(*k, d.len()),
        })
        .collect();
    Ok((groups, data.concat()))
}

pub(crate) fn group_of(kind: GroupKind, count: usize) -> Group {
    match kind {
        GroupKind::Expression => Group::Expression { count },
        GroupKind::Global => Group::Global,
        GroupKind::Neck => Group::Neck,
        GroupKind::Jaw => Group::Jaw,
        GroupKind::Eyes => Group::Eyes,
        GroupKind::Arkit => Group::Arkit,
        GroupKind::Vertices => Group::Vertices { count },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertex_chunks_fit() {
        for budget in [200, 576, 1400, 4000] {
            let k = vertices_per_chunk("/facecast/x/vertices", budget).unwrap();
            let size = |k: usize| {
                message_size(&OscMessage {
                    addr: "/facecast/x/vertices".into(),
                    args: std::iter::once(OscType::Int(0))
                        .chain(std::iter::repeat_n(OscType::Float(0.0), 3 * k))
                        .collect(),
                })
            };
            assert!(size(k) <= budget && size(k + 1) > budget, "{budget}: {k}");
        }
        assert!(vertices_per_chunk("/facecast/x/vertices", 30).is_none());
    }
}
