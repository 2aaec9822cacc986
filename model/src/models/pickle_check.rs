//! A bounds check of a PyTorch checkpoint's pickle before candle's reader runs on it.
//!
//! candle's pickle reader (`candle_core::pickle`) trusts the stream: a string's declared length
//! is allocated before it is read (4 bytes can ask for 4 GB), every memo get and put copies the
//! whole object (5 bytes of `BINPUT`, `BINGET`, `TUPLE2` double an object, so a tiny file
//! becomes a memory and time bomb), nesting is unbounded (candle clones, compares and drops its
//! objects recursively) and a `LONG1` of more than 8 bytes overflows a shift. This pass walks
//! the opcodes candle knows with the same stack effects, tracking only each object's size (nodes)
//! and depth, and refuses a stream that would go past [`limits`](super::manifest::limits) before
//! candle builds anything. The checkpoints torch writes are far inside them
//! (tests/checkpoint_fuzz.rs reads the repository's torch-written fixtures through it).

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use super::manifest::limits::{PICKLE_BYTES, PICKLE_DEPTH, PICKLE_OBJECTS};
use crate::{Error, Result};

/// What the stack machine needs to know of an object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Mark,
    List,
    Dict,
    /// `collections.OrderedDict` or `defaultdict`: reducing it makes an empty dict.
    DictClass,
    Other,
}

#[derive(Clone, Copy, Debug)]
struct Item {
    kind: Kind,
    /// Objects in the tree (this one included).
    size: u64,
    /// Nesting depth (a leaf is 1).
    depth: u32,
}

struct Machine {
    stack: Vec<Item>,
    memo: HashMap<u32, Item>,
    /// Objects created or copied so far: candle's work and, at most, its memory.
    created: u64,
}

impl Machine {
    fn grow(&mut self, n: u64) -> std::result::Result<(), String> {
        self.created = self.created.saturating_add(n);
        if self.created > PICKLE_OBJECTS {
            return Err(format!(
                "the pickle builds more than {PICKLE_OBJECTS} objects (memo copies included); \
                 a state dict needs a few dozen per tensor"
            ));
        }
        Ok(())
    }

    fn push(&mut self, item: Item) -> std::result::Result<(), String> {
        if item.depth > PICKLE_DEPTH {
            return Err(format!(
                "the pickle nests objects deeper than {PICKLE_DEPTH}"
            ));
        }
        self.stack.push(item);
        Ok(())
    }

    fn leaf(&mut self, kind: Kind) -> std::result::Result<(), String> {
        self.grow(1)?;
        self.push(Item {
            kind,
            size: 1,
            depth: 1,
        })
    }

    /// A new object holding `children`.
    fn node(&mut self, kind: Kind, children: &[Item]) -> std::result::Result<(), String> {
        self.grow(1)?;
        let size = children.iter().fold(1u64, |s, c| s.saturating_add(c.size));
        let depth = children.iter().map(|c| c.depth).max().unwrap_or(0) + 1;
        self.push(Item { kind, size, depth })
    }

    fn pop(&mut self) -> std::result::Result<Item, String> {
        self.stack
            .pop()
            .ok_or_else(|| "a value is taken from an empty stack".to_string())
    }

    fn pop_to_mark(&mut self) -> std::result::Result<Vec<Item>, String> {
        let at = self
            .stack
            .iter()
            .rposition(|i| i.kind == Kind::Mark)
            .ok_or_else(|| "no mark on the stack".to_string())?;
        let items = self.stack.split_off(at + 1);
        self.stack.pop();
        Ok(items)
    }

    /// Adds `items` to the container on top of the stack, which must be `kind`.
    fn extend_last(&mut self, kind: Kind, items: &[Item]) -> std::result::Result<(), String> {
        let last = self
            .stack
            .last_mut()
            .ok_or_else(|| "a value is taken from an empty stack".to_string())?;
        if last.kind != kind {
            return Err(format!("expected a {kind:?} on the stack"));
        }
        for i in items {
            last.size = last.size.saturating_add(i.size);
            last.depth = last.depth.max(i.depth + 1);
        }
        if last.depth > PICKLE_DEPTH {
            return Err(format!(
                "the pickle nests objects deeper than {PICKLE_DEPTH}"
            ));
        }
        Ok(())
    }

    fn memo_put(&mut self, id: u32) -> std::result::Result<(), String> {
        let top = *self
            .stack
            .last()
            .ok_or_else(|| "a memo put on an empty stack".to_string())?;
        self.grow(top.size)?;
        self.memo.insert(id, top);
        Ok(())
    }

    fn memo_get(&mut self, id: u32) -> std::result::Result<(), String> {
        let item = *self
            .memo
            .get(&id)
            .ok_or_else(|| format!("memo entry {id} is read before it is written"))?;
        self.grow(item.size)?;
        self.push(item)
    }
}

/// Bytes of the stream after `pos`, or an error naming what they were for.
fn take<'a>(
    data: &'a [u8],
    pos: &mut usize,
    n: usize,
    what: &str,
) -> std::result::Result<&'a [u8], String> {
    let rest = data.len() - *pos;
    if n > rest {
        return Err(format!(
            "{what} of {n} bytes at byte {} runs past the end of the pickle ({rest} bytes left)",
            *pos
        ));
    }
    let s = &data[*pos..*pos + n];
    *pos += n;
    Ok(s)
}

fn u32_at(data: &[u8], pos: &mut usize, what: &str) -> std::result::Result<u32, String> {
    let b = take(data, pos, 4, what)?;
    Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// A `GLOBAL` argument: the bytes up to a newline (or the end), as candle reads them.
fn line(data: &[u8], pos: &mut usize) -> String {
    let rest = &data[*pos..];
    let line = match rest.iter().position(|b| *b == b'\n') {
        Some(n) => {
            *pos += n + 1;
            &rest[..n]
        }
        None => {
            *pos = data.len();
            rest
        }
    };
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    String::from_utf8_lossy(line).into_owned()
}

/// Checks one pickle stream; the error says what and at which byte.
pub(crate) fn check_pickle(data: &[u8]) -> std::result::Result<(), String> {
    let mut m = Machine {
        stack: Vec::new(),
        memo: HashMap::new(),
        created: 0,
    };
    let mut pos = 0usize;
    loop {
        let at = pos;
        let Some(&op) = data.get(pos) else {
            return Err(format!(
                "the pickle ends at byte {pos} without a STOP opcode"
            ));
        };
        pos += 1;
        let r: std::result::Result<(), String> = match op {
            0x80 => take(data, &mut pos, 1, "a protocol number").map(|_| ()),
            b'c' => {
                let module = line(data, &mut pos);
                let class = line(data, &mut pos);
                let kind = if module == "collections"
                    && (class == "OrderedDict" || class == "defaultdict")
                {
                    Kind::DictClass
                } else {
                    Kind::Other
                };
                m.leaf(kind)
            }
            b'K' => take(data, &mut pos, 1, "an int").and_then(|_| m.leaf(Kind::Other)),
            b'M' => take(data, &mut pos, 2, "an int").and_then(|_| m.leaf(Kind::Other)),
            b'J' => take(data, &mut pos, 4, "an int").and_then(|_| m.leaf(Kind::Other)),
            b'G' => take(data, &mut pos, 8, "a float").and_then(|_| m.leaf(Kind::Other)),
            b'X' => u32_at(data, &mut pos, "a string length")
                .and_then(|n| take(data, &mut pos, n as usize, "a string"))
                .and_then(|_| m.leaf(Kind::Other)),
            0x8a => {
                let n = *take(data, &mut pos, 1, "a long's length")?
                    .first()
                    .unwrap_or(&0);
                if n > 8 {
                    Err(format!("a long of {n} bytes (at most 8 are read)"))
                } else {
                    take(data, &mut pos, n as usize, "a long").and_then(|_| m.leaf(Kind::Other))
                }
            }
            b'N' | 0x88 | 0x89 | b')' => m.leaf(Kind::Other),
            b'}' | b'd' => m.leaf(Kind::Dict),
            b']' => m.leaf(Kind::List),
            b'(' => m.leaf(Kind::Mark),
            b'Q' => m.pop().and_then(|id| m.node(Kind::Other, &[id])),
            b't' => m
                .pop_to_mark()
                .and_then(|items| m.node(Kind::Other, &items)),
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                (0..n)
                    .map(|_| m.pop())
                    .collect::<std::result::Result<Vec<_>, _>>()
                    .and_then(|items| m.node(Kind::Other, &items))
            }
            b'a' => m.pop().and_then(|v| m.extend_last(Kind::List, &[v])),
            b'e' => m
                .pop_to_mark()
                .and_then(|items| m.extend_last(Kind::List, &items)),
            b's' => (0..2)
                .map(|_| m.pop())
                .collect::<std::result::Result<Vec<_>, _>>()
                .and_then(|kv| m.extend_last(Kind::Dict, &kv)),
            b'u' => m.pop_to_mark().and_then(|items| {
                if items.len() % 2 != 0 {
                    Err("setitems with an odd number of objects".to_string())
                } else {
                    m.extend_last(Kind::Dict, &items)
                }
            }),
            b'b' => {
                let args = m.pop()?;
                let obj = m.pop()?;
                if obj.kind == Kind::Dict && args.kind == Kind::Dict {
                    // The two dicts are merged, nothing is copied.
                    m.push(Item {
                        kind: Kind::Dict,
                        size: obj.size.saturating_add(args.size),
                        depth: obj.depth.max(args.depth),
                    })
                } else {
                    m.node(Kind::Other, &[obj, args])
                }
            }
            b'R' => {
                let args = m.pop()?;
                let callable = m.pop()?;
                if callable.kind == Kind::DictClass {
                    m.leaf(Kind::Dict)
                } else {
                    m.node(Kind::Other, &[callable, args])
                }
            }
            0x81 => {
                let args = m.pop()?;
                let class = m.pop()?;
                m.node(Kind::Other, &[class, args])
            }
            b'h' => take(data, &mut pos, 1, "a memo index").and_then(|b| m.memo_get(b[0] as u32)),
            b'j' => u32_at(data, &mut pos, "a memo index").and_then(|i| m.memo_get(i)),
            b'q' => take(data, &mut pos, 1, "a memo index").and_then(|b| m.memo_put(b[0] as u32)),
            b'r' => u32_at(data, &mut pos, "a memo index").and_then(|i| m.memo_put(i)),
            b'.' => return Ok(()),
            other => Err(format!("unknown opcode 0x{other:02x}")),
        };
        r.map_err(|e| format!("{e} (opcode at byte {at})"))?;
    }
}

/// Every `data.pkl` of a checkpoint zip within the limits ([`check_pickle`]), before candle
/// reads it. Errors name the file and the entry.
pub(crate) fn check_pth_pickles(path: &Path) -> Result<()> {
    let file_err = |message: String| Error::File {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| {
        file_err(format!(
            "not a PyTorch checkpoint (a torch.save zip archive): {e}"
        ))
    })?;
    let names = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<std::result::Result<Vec<String>, _>>()
        .map_err(|e| file_err(format!("a file name in the checkpoint zip: {e}")))?;
    for name in names.into_iter().filter(|n| n.ends_with("data.pkl")) {
        let entry = zip
            .by_name(&name)
            .map_err(|e| file_err(format!("cannot read `{name}` in the checkpoint: {e}")))?;
        let mut data = Vec::new();
        entry
            .take(PICKLE_BYTES + 1)
            .read_to_end(&mut data)
            .map_err(|e| file_err(format!("cannot read `{name}` in the checkpoint: {e}")))?;
        if data.len() as u64 > PICKLE_BYTES {
            return Err(file_err(format!(
                "`{name}` is larger than {PICKLE_BYTES} bytes; a state dict's pickle is a few \
                 hundred bytes per tensor"
            )));
        }
        check_pickle(&data).map_err(|e| file_err(format!("`{name}`: malformed pickle: {e}")))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_doubling_memo_bomb_is_refused() {
        // [] then 64 × (BINPUT 0, BINGET 0, TUPLE2): 2^64 objects for candle.
        let mut p = vec![0x80, 2, b']'];
        for _ in 0..64 {
            p.extend([b'q', 0, b'h', 0, 0x86]);
        }
        p.push(b'.');
        let e = check_pickle(&p).unwrap_err();
        assert!(e.contains("more than 1000000 objects"), "{e}");
    }

    #[test]
    fn lengths_past_the_end_and_long_longs_are_refused() {
        let e = check_pickle(&[0x80, 2, b'X', 0xff, 0xff, 0xff, 0xff, b'a']).unwrap_err();
        assert!(
            e.contains("a string of 4294967295 bytes at byte 7 runs past the end"),
            "{e}"
        );
        let e = check_pickle(&[0x8a, 9, 1, 2, 3, 4, 5, 6, 7, 8, 9, b'.']).unwrap_err();
        assert!(e.contains("a long of 9 bytes"), "{e}");
    }

    #[test]
    fn deep_nesting_is_refused() {
        // None in 1000 nested one-tuples.
        let mut deep = vec![b'N'];
        deep.extend([0x85; 1000]);
        deep.push(b'.');
        assert!(check_pickle(&deep).unwrap_err().contains("deeper than 256"));
        // A list appended to 1000 times is 2 deep, however long.
        let mut long = vec![b']'];
        for _ in 0..1000 {
            long.extend([b']', b'a']);
        }
        long.push(b'.');
        assert!(check_pickle(&long).is_ok());
    }
}
