//! A restricted pickle VM for `torch.save` streams (protocols 2–5).
//!
//! Nothing in the stream is ever executed: `GLOBAL` may name only the allow-listed constructors in
//! `torch::Global`, each of which `REDUCE` maps to a fixed Rust builder. Objects live in an arena so memo
//! references keep Python's aliasing (a dict filled after `BINPUT` is the same dict on `BINGET`);
//! the final tree is copied out under a node and byte budget so shared sub-objects cannot blow up
//! memory.

use std::collections::HashMap;
use std::sync::Arc;

use crate::error::CheckpointError;
use crate::tensor::{StorageRef, TensorRef};
use crate::value::Value;

type Id = usize;

/// Nested containers deeper than this are rejected (torch checkpoints nest ~5 levels).
const MAX_DEPTH: usize = 256;
/// The copied-out tree may hold this many nodes per arena node (plus a small floor): real
/// checkpoints share little, while memo-sharing bombs would otherwise grow exponentially.
const TREE_NODES_PER_ARENA_NODE: usize = 2;
const TREE_NODES_FLOOR: usize = 1024;
/// The copied-out tree may hold this many heap bytes (strings, byte strings, tensor metadata)
/// per stream byte (plus a floor). Unshared, every string is copied once from the stream and a
/// tensor's shape and stride take at most 8 bytes per stream byte of their ints (the fixture
/// checkpoint uses 0.4 per stream byte); a memo reference to a 1 MiB string costs 2 stream
/// bytes and would otherwise copy 1 MiB.
const TREE_BYTES_PER_STREAM_BYTE: usize = 4;
const TREE_BYTES_FLOOR: usize = 1 << 20;
/// The VM may copy or hash this many bytes of strings and ids per stream byte (plus a floor):
/// strings are shared, so a stream reads each once or twice (the fixture checkpoint 1.5 per
/// byte), but a byte string encoded again or a tuple iterated again per memo reference is not.
const WORK_PER_STREAM_BYTE: usize = 16;
const WORK_FLOOR: usize = 1 << 20;

/// What the copied-out tree may still take.
struct TreeBudget {
    nodes: usize,
    bytes: usize,
}

impl TreeBudget {
    fn charge(&mut self, nodes: usize, bytes: usize, at: usize) -> Result<(), CheckpointError> {
        let left = self
            .nodes
            .checked_sub(nodes)
            .zip(self.bytes.checked_sub(bytes));
        let (n, b) = left.ok_or_else(|| {
            CheckpointError::pickle(
                at,
                "object tree too large: memo references copy more than the stream holds",
            )
        })?;
        (self.nodes, self.bytes) = (n, b);
        Ok(())
    }
}

/// A dict key as the index compares it: a string by its interned symbol (equal strings share
/// one), so a memo reference to a long key is neither copied nor hashed again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum DictKey {
    Str(Sym),
    Int(i64),
}

/// Index of a distinct string in `Vm::strings`.
type Sym = usize;

#[derive(Debug)]
enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    /// The text, shared by every memo reference and equal string, and its symbol.
    Str(Arc<str>, Sym),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    /// Entries in insertion order, plus an index so repeated keys are found without quadratic
    /// scans on large state dicts.
    Dict(Vec<(Id, Id)>, HashMap<DictKey, usize>),
    Global(Global),
    Storage(StorageRef),
    Tensor(TensorRef),
}

struct Vm<'a> {
    data: &'a [u8],
    pos: usize,
    /// Offset of the opcode being executed, for error messages.
    op_pos: usize,
    nodes: Vec<Node>,
    stack: Vec<Id>,
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
    /// Every distinct string of the stream, hashed once when it is read.
    strings: HashMap<Arc<str>, Sym>,
    /// Bytes of strings and ids the VM copied or hashed (not the copied-out tree, which
    /// [`TreeBudget`] bounds): linear in the stream unless memo references repeat the cost.
    work: std::cell::Cell<usize>,
}

/// Unpickles a torch `data.pkl` stream into a [`Value`] tree.
pub fn unpickle(data: &[u8]) -> Result<Value, CheckpointError> {
    unpickle_with_work(data).0
}

/// [`unpickle`], with the VM's work in bytes (see `Vm::work`).
pub(crate) fn unpickle_with_work(data: &[u8]) -> (Result<Value, CheckpointError>, usize) {
    let mut vm = Vm {
        data,
        pos: 0,
        op_pos: 0,
        nodes: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        strings: HashMap::new(),
        work: std::cell::Cell::new(0),
    };
    let value = vm.run().and_then(|root| {
        let mut budget = TreeBudget {
            nodes: vm.nodes.len() * TREE_NODES_PER_ARENA_NODE + TREE_NODES_FLOOR,
            bytes: data.len().saturating_mul(TREE_BYTES_PER_STREAM_BYTE) + TREE_BYTES_FLOOR,
        };
        vm.to_value(root, 0, &mut budget)
    });
    (value, vm.work.get())
}

impl<'a> Vm<'a> {
    fn err(&self, detail: impl Into<String>) -> CheckpointError {
        CheckpointError::pickle(self.op_pos, detail)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CheckpointError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| self.err("stream truncated inside an opcode argument"))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, CheckpointError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, CheckpointError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, CheckpointError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, CheckpointError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A length prefix that must fit in the remaining stream (so it can't drive a huge allocation).
    fn len_u64(&mut self, n: u64) -> Result<usize, CheckpointError> {
        usize::try_from(n)
            .ok()
            .filter(|&n| n <= self.data.len() - self.pos)
            .ok_or_else(|| self.err("length prefix exceeds the stream"))
    }

    fn line(&mut self) -> Result<&'a str, CheckpointError> {
        let rest = &self.data[self.pos..];
        let nl = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.err("unterminated GLOBAL line"))?;
        self.pos += nl + 1;
        std::str::from_utf8(&rest[..nl]).map_err(|_| self.err("GLOBAL name is not UTF-8"))
    }

    /// The node of a string read from the stream: hashed once here, shared from then on.
    fn intern(&mut self, text: String) -> Result<Node, CheckpointError> {
        self.count_work(text.len())?;
        if let Some((shared, &sym)) = self.strings.get_key_value(text.as_str()) {
            return Ok(Node::Str(shared.clone(), sym));
        }
        let sym = self.strings.len();
        let shared: Arc<str> = text.into();
        self.strings.insert(shared.clone(), sym);
        Ok(Node::Str(shared, sym))
    }

    fn count_work(&self, bytes: usize) -> Result<(), CheckpointError> {
        let work = self.work.get().saturating_add(bytes);
        self.work.set(work);
        let cap = self.data.len().saturating_mul(WORK_PER_STREAM_BYTE) + WORK_FLOOR;
        if work > cap {
            return Err(self.err(format!(
                "too much work: {work} bytes copied or hashed for a {}-byte stream (memo references repeat large objects)",
                self.data.len()
            )));
        }
        Ok(())
    }

    fn utf8(&self, b: &[u8]) -> Result<String, CheckpointError> {
        self.count_work(b.len())?;
        String::from_utf8(b.to_vec()).map_err(|_| self.err("string is not valid UTF-8"))
    }

    fn push_node(&mut self, n: Node) {
        self.nodes.push(n);
        self.stack.push(self.nodes.len() - 1);
    }

    fn pop(&mut self) -> Result<Id, CheckpointError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        self.stack.pop().ok_or_else(|| self.err("stack underflow"))
    }

    fn top(&self) -> Result<Id, CheckpointError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        self.stack
            .last()
            .copied()
            .ok_or_else(|| self.err("stack underflow"))
    }

    /// Pops everything above the last MARK (and the mark itself).
    fn pop_mark(&mut self) -> Result<Vec<Id>, CheckpointError> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| self.err("no MARK on the stack"))?;
        if m > self.stack.len() {
            return Err(self.err("MARK above the stack top"));
        }
        Ok(self.stack.split_off(m))
    }

    fn memo_get(&mut self, key: u32) -> Result<(), CheckpointError> {
        let id = *self
            .memo
            .get(&key)
            .ok_or_else(|| self.err(format!("memo key {key} was never stored")))?;
        self.stack.push(id);
        Ok(())
    }

    fn memo_put(&mut self, key: u32) -> Result<(), CheckpointError> {
        let id = self.top()?;
        self.memo.insert(key, id);
        Ok(())
    }

    fn run(&mut self) -> Result<Id, CheckpointError> {
        loop {
            self.op_pos = self.pos;
            let op = self
                .u8()
                .map_err(|_| self.err("stream ended before STOP"))?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.err(format!("unsupported pickle protocol {proto}")));
                    }
                }
                // FRAME: a length hint for buffered readers; the stream is already in memory.
                0x95 => {
                    self.u64()?;
                }
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                b'N' => self.push_node(Node::None),
                0x88 => self.push_node(Node::Bool(true)),
                0x89 => self.push_node(Node::Bool(false)),
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push_node(Node::Int(v));
                }
                b'M' => {
                    let v = self.u16()? as i64;
                    self.push_node(Node::Int(v));
                }
                b'J' => {
                    let v = self.u32()? as i32 as i64;
                    self.push_node(Node::Int(v));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    let v = self.long_le(b)?;
                    self.push_node(Node::Int(v));
                }
                0x8b => {
                    let n = self.u32()? as u64;
                    let n = self.len_u64(n)?;
                    let b = self.take(n)?;
                    let v = self.long_le(b)?;
                    self.push_node(Node::Int(v));
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push_node(Node::Float(f64::from_be_bytes(a)));
                }
                b'X' | 0x8c | 0x8d | b'B' | b'C' | 0x8e => {
                    let n = match op {
                        0x8c | b'C' => self.u8()? as u64,
                        b'X' | b'B' => self.u32()? as u64,
                        _ => self.u64()?,
                    };
                    let n = self.len_u64(n)?;
                    let b = self.take(n)?;
                    let node = if matches!(op, b'B' | b'C' | 0x8e) {
                        Node::Bytes(b.to_vec())
                    } else {
                        let text = self.utf8(b)?;
                        self.intern(text)?
                    };
                    self.push_node(node);
                }
                b')' => self.push_node(Node::Tuple(Vec::new())),
                b']' => self.push_node(Node::List(Vec::new())),
                b'}' => self.push_node(Node::Dict(Vec::new(), HashMap::new())),
                b't' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::Tuple(items));
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::List(items));
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::Dict(Vec::new(), HashMap::new()));
                    let d = self.top()?;
                    self.set_items(d, &items)?;
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push_node(Node::Tuple(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    self.append(l, &[v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    self.append(l, &items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    self.set_items(d, &[k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let d = self.top()?;
                    self.set_items(d, &items)?;
                }
                b'q' => {
                    let k = self.u8()? as u32;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()?;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k =
                        u32::try_from(self.memo.len()).map_err(|_| self.err("memo overflow"))?;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u32;
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()?;
                    self.memo_get(k)?;
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.global(module, name)?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Node::Str(m, _), Node::Str(n, _)) =
                        (&self.nodes[module], &self.nodes[name])
                    else {
                        return Err(self.err("STACK_GLOBAL operands are not strings"));
                    };
                    let (m, n) = (m.clone(), n.clone());
                    self.global(&m, &n)?;
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let st = self.persistent_storage(pid)?;
                    self.push_node(Node::Storage(st));
                }
                b'R' => {
                    let args = self.pop()?;
                    let func = self.pop()?;
                    let node = self.reduce(func, args)?;
                    self.push_node(node);
                }
                // BUILD sets attributes (OrderedDict `_metadata`, tensor hooks); data needs none of them.
                b'b' => {
                    self.pop()?;
                    self.top()?;
                }
                other => {
                    return Err(self.err(format!(
                        "unsupported pickle opcode 0x{other:02x} ({:?})",
                        other as char
                    )))
                }
            }
        }
    }

    fn long_le(&self, b: &[u8]) -> Result<i64, CheckpointError> {
        if b.len() > 8 {
            return Err(self.err("integer wider than 64 bits"));
        }
        if b.is_empty() {
            return Ok(0);
        }
        let neg = b[b.len() - 1] & 0x80 != 0;
        let mut a = if neg { [0xFFu8; 8] } else { [0u8; 8] };
        a[..b.len()].copy_from_slice(b);
        Ok(i64::from_le_bytes(a))
    }

    fn global(&mut self, module: &str, name: &str) -> Result<(), CheckpointError> {
        let g = Global::resolve(module, name).ok_or_else(|| CheckpointError::UnknownGlobal {
            module: module.to_string(),
            name: name.to_string(),
        })?;
        self.push_node(Node::Global(g));
        Ok(())
    }

    fn append(&mut self, list: Id, items: &[Id]) -> Result<(), CheckpointError> {
        match &mut self.nodes[list] {
            Node::List(l) => {
                l.extend_from_slice(items);
                Ok(())
            }
            _ => Err(self.err("APPEND target is not a list")),
        }
    }

    fn set_items(&mut self, dict: Id, kv: &[Id]) -> Result<(), CheckpointError> {
        if kv.len() & 1 == 1 {
            return Err(self.err("SETITEMS with an odd number of items"));
        }
        let keys: Vec<Option<DictKey>> = kv
            .chunks_exact(2)
            .map(|p| match &self.nodes[p[0]] {
                Node::Str(_, sym) => Some(DictKey::Str(*sym)),
                Node::Int(i) => Some(DictKey::Int(*i)),
                _ => None,
            })
            .collect();
        let Node::Dict(entries, index) = &mut self.nodes[dict] else {
            return Err(self.err("SETITEM target is not a dict"));
        };
        let mut repeated = None;
        for (pair, key) in kv.chunks_exact(2).zip(keys) {
            if let Some(k) = key {
                // Python keeps the last value; a pickled dict never repeats a key, so a stream
                // that does is refused rather than letting a later entry replace a tensor.
                if index.contains_key(&k) {
                    repeated = Some(pair[0]);
                    break;
                }
                index.insert(k, entries.len());
            }
            entries.push((pair[0], pair[1]));
        }
        match repeated.map(|k| &self.nodes[k]) {
            None => Ok(()),
            Some(key) => Err(CheckpointError::DuplicateName {
                what: "pickled dict key",
                name: match key {
                    Node::Str(s, _) => s.to_string(),
                    Node::Int(i) => i.to_string(),
                    _ => unreachable!("only strings and ints are indexed"),
                },
            }),
        }
    }

    fn to_value(
        &self,
        id: Id,
        depth: usize,
        budget: &mut TreeBudget,
    ) -> Result<Value, CheckpointError> {
        if depth > MAX_DEPTH {
            return Err(CheckpointError::pickle(
                self.data.len(),
                "object nesting too deep",
            ));
        }
        let heap_bytes = match &self.nodes[id] {
            Node::Str(s, _) => s.len(),
            Node::Bytes(b) => b.len(),
            Node::Tensor(t) => {
                t.storage.key.len()
                    + t.storage.location.len()
                    + 8 * (t.shape.len() + t.stride.len())
            }
            _ => 0,
        };
        budget.charge(1, heap_bytes, self.data.len())?;
        let seq = |ids: &[Id], budget: &mut TreeBudget| -> Result<Vec<Value>, CheckpointError> {
            ids.iter()
                .map(|&i| self.to_value(i, depth + 1, budget))
                .collect()
        };
        Ok(match &self.nodes[id] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(f) => Value::Float(*f),
            Node::Str(s, _) => Value::Str(s.to_string()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::List(l) => Value::List(seq(l, budget)?),
            Node::Tuple(t) => Value::Tuple(seq(t, budget)?),
            Node::Dict(entries, _) => {
                let mut out = Vec::with_capacity(entries.len());
                for &(k, v) in entries {
                    out.push((
                        self.to_value(k, depth + 1, budget)?,
                        self.to_value(v, depth + 1, budget)?,
                    ));
                }
                Value::Dict(out)
            }
            Node::Tensor(t) => Value::Tensor(t.clone()),
            Node::Global(g) => {
                return Err(CheckpointError::Structure(format!(
                    "the object contains a bare callable {g:?}, not data"
                )))
            }
            Node::Storage(s) => {
                return Err(CheckpointError::Structure(format!(
                    "the object contains a bare storage {} outside a tensor",
                    s.key
                )))
            }
        })
    }
}

mod torch;

#[cfg(test)]
mod tests;

use torch::Global;
