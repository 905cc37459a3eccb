//! A restricted pickle VM for `torch.save` streams (protocols 2–5).
//!
//! Nothing in the stream is ever executed: `GLOBAL` may name only the allow-listed constructors in
//! [`Global`], each of which `REDUCE` maps to a fixed Rust builder. Objects live in an arena so memo
//! references keep Python's aliasing (a dict filled after `BINPUT` is the same dict on `BINGET`);
//! the final tree is copied out under a node budget so shared sub-objects cannot blow up memory.

use std::collections::HashMap;

use crate::error::CheckpointError;
use crate::tensor::{DType, StorageRef, TensorRef};
use crate::value::Value;

type Id = usize;

/// Nested containers deeper than this are rejected (torch checkpoints nest ~5 levels).
const MAX_DEPTH: usize = 256;
/// The copied-out tree may hold this many nodes per arena node (plus a small floor): real
/// checkpoints share little, while memo-sharing bombs would otherwise grow exponentially.
const TREE_NODES_PER_ARENA_NODE: usize = 2;
const TREE_NODES_FLOOR: usize = 1024;

/// The only callables a stream may reference.
#[derive(Debug, Clone, PartialEq)]
enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    RebuildParameterWithState,
    CodecsEncode,
    StorageType(DType),
}

impl Global {
    fn resolve(module: &str, name: &str) -> Option<Global> {
        Some(match (module, name) {
            ("collections", "OrderedDict") => Global::OrderedDict,
            ("torch._utils", "_rebuild_tensor_v2") => Global::RebuildTensorV2,
            ("torch._utils", "_rebuild_parameter") => Global::RebuildParameter,
            ("torch._utils", "_rebuild_parameter_with_state") => Global::RebuildParameterWithState,
            ("_codecs", "encode") => Global::CodecsEncode,
            ("torch", n) => Global::StorageType(DType::from_storage_name(n)?),
            _ => return None,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
enum DictKey {
    Str(String),
    Int(i64),
}

#[derive(Debug)]
enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    /// Entries in insertion order, plus an index so repeated keys replace (dict semantics)
    /// without quadratic scans on large state dicts.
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
}

/// Unpickles a torch `data.pkl` stream into a [`Value`] tree.
pub fn unpickle(data: &[u8]) -> Result<Value, CheckpointError> {
    let mut vm = Vm {
        data,
        pos: 0,
        op_pos: 0,
        nodes: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    let root = vm.run()?;
    let mut budget = vm.nodes.len() * TREE_NODES_PER_ARENA_NODE + TREE_NODES_FLOOR;
    vm.to_value(root, 0, &mut budget)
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

    fn utf8(&self, b: &[u8]) -> Result<String, CheckpointError> {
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
                        Node::Str(self.utf8(b)?)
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
                    let (Node::Str(m), Node::Str(n)) = (&self.nodes[module], &self.nodes[name])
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
                Node::Str(s) => Some(DictKey::Str(s.clone())),
                Node::Int(i) => Some(DictKey::Int(*i)),
                _ => None,
            })
            .collect();
        let Node::Dict(entries, index) = &mut self.nodes[dict] else {
            return Err(self.err("SETITEM target is not a dict"));
        };
        for (pair, key) in kv.chunks_exact(2).zip(keys) {
            let slot = key.as_ref().and_then(|k| index.get(k)).copied();
            match slot {
                Some(i) => entries[i].1 = pair[1],
                None => {
                    if let Some(k) = key {
                        index.insert(k, entries.len());
                    }
                    entries.push((pair[0], pair[1]));
                }
            }
        }
        Ok(())
    }

    fn tuple_items(&self, id: Id, what: &str) -> Result<Vec<Id>, CheckpointError> {
        match &self.nodes[id] {
            Node::Tuple(t) => Ok(t.clone()),
            _ => Err(self.err(format!("{what} is not a tuple"))),
        }
    }

    fn int(&self, id: Id, what: &str) -> Result<i64, CheckpointError> {
        match self.nodes[id] {
            Node::Int(i) => Ok(i),
            _ => Err(self.err(format!("{what} is not an int"))),
        }
    }

    fn nonneg(&self, id: Id, what: &str) -> Result<u64, CheckpointError> {
        u64::try_from(self.int(id, what)?).map_err(|_| self.err(format!("{what} is negative")))
    }

    fn str(&self, id: Id, what: &str) -> Result<String, CheckpointError> {
        match &self.nodes[id] {
            Node::Str(s) => Ok(s.clone()),
            _ => Err(self.err(format!("{what} is not a string"))),
        }
    }

    /// `('storage', <StorageType>, key, location, numel)` as written by torch's `persistent_id`.
    fn persistent_storage(&self, pid: Id) -> Result<StorageRef, CheckpointError> {
        let t = self.tuple_items(pid, "persistent id")?;
        if t.len() != 5 || self.str(t[0], "persistent id tag")? != "storage" {
            return Err(
                self.err("persistent id is not a ('storage', type, key, location, numel) tuple")
            );
        }
        let dtype = match &self.nodes[t[1]] {
            Node::Global(Global::StorageType(d)) => *d,
            _ => return Err(self.err("persistent id storage type is not a torch storage class")),
        };
        Ok(StorageRef {
            key: self.str(t[2], "storage key")?,
            dtype,
            location: self.str(t[3], "storage location")?,
            numel: self.nonneg(t[4], "storage numel")?,
        })
    }

    fn reduce(&self, func: Id, args: Id) -> Result<Node, CheckpointError> {
        let Node::Global(g) = &self.nodes[func] else {
            return Err(self.err("REDUCE on something that is not an allow-listed global"));
        };
        let a = self.tuple_items(args, "REDUCE arguments")?;
        match g {
            Global::OrderedDict => {
                if !a.is_empty() {
                    return Err(self.err("OrderedDict(...) with arguments is not supported"));
                }
                Ok(Node::Dict(Vec::new(), HashMap::new()))
            }
            Global::RebuildTensorV2 => {
                // (storage, storage_offset, size, stride, requires_grad, backward_hooks[, metadata])
                if !(6..=7).contains(&a.len()) {
                    return Err(self.err(format!(
                        "_rebuild_tensor_v2 takes 6 or 7 arguments, got {}",
                        a.len()
                    )));
                }
                let Node::Storage(st) = &self.nodes[a[0]] else {
                    return Err(
                        self.err("_rebuild_tensor_v2 storage argument is not a persistent storage")
                    );
                };
                let offset = self.nonneg(a[1], "storage offset")?;
                let shape = self
                    .tuple_items(a[2], "tensor size")?
                    .into_iter()
                    .map(|i| {
                        let v = self.nonneg(i, "tensor size")?;
                        usize::try_from(v).map_err(|_| self.err("tensor size too large"))
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let stride = self
                    .tuple_items(a[3], "tensor stride")?
                    .into_iter()
                    .map(|i| self.nonneg(i, "tensor stride"))
                    .collect::<Result<Vec<_>, _>>()?;
                let t = TensorRef::new(st.clone(), offset, shape, stride).map_err(|e| match e {
                    CheckpointError::BadTensor { context, detail } => CheckpointError::BadTensor {
                        context: format!("at pickle byte {} {context}", self.op_pos),
                        detail,
                    },
                    other => other,
                })?;
                Ok(Node::Tensor(t))
            }
            Global::RebuildParameter => {
                // (data, requires_grad, backward_hooks): a Parameter is its tensor for our purposes.
                match a.first().map(|&i| &self.nodes[i]) {
                    Some(Node::Tensor(t)) if a.len() == 3 => Ok(Node::Tensor(t.clone())),
                    _ => Err(self.err("_rebuild_parameter expects (tensor, requires_grad, hooks)")),
                }
            }
            Global::RebuildParameterWithState => {
                // (data, requires_grad, backward_hooks, state): the Python-side state is attributes only.
                match a.first().map(|&i| &self.nodes[i]) {
                    Some(Node::Tensor(t)) if a.len() == 4 => Ok(Node::Tensor(t.clone())),
                    _ => Err(self.err("_rebuild_parameter_with_state expects (tensor, requires_grad, hooks, state)")),
                }
            }
            Global::CodecsEncode => {
                // Protocol 2 pickles `bytes` as _codecs.encode(str, 'latin1').
                if a.len() != 2 {
                    return Err(self.err("_codecs.encode expects (str, encoding)"));
                }
                let s = self.str(a[0], "_codecs.encode text")?;
                let enc = self.str(a[1], "_codecs.encode encoding")?;
                match enc.as_str() {
                    "latin1" | "latin-1" => s
                        .chars()
                        .map(|c| {
                            u8::try_from(c as u32).map_err(|_| self.err("non-latin1 character"))
                        })
                        .collect::<Result<Vec<u8>, _>>()
                        .map(Node::Bytes),
                    "utf-8" | "utf8" => Ok(Node::Bytes(s.into_bytes())),
                    other => Err(self.err(format!("_codecs.encode with encoding {other:?}"))),
                }
            }
            Global::StorageType(_) => Err(self.err("calling a storage class is not supported")),
        }
    }

    fn to_value(&self, id: Id, depth: usize, budget: &mut usize) -> Result<Value, CheckpointError> {
        if depth > MAX_DEPTH {
            return Err(CheckpointError::pickle(
                self.data.len(),
                "object nesting too deep",
            ));
        }
        *budget = budget
            .checked_sub(1)
            .ok_or_else(|| CheckpointError::pickle(self.data.len(), "object tree too large"))?;
        let seq = |ids: &[Id], budget: &mut usize| -> Result<Vec<Value>, CheckpointError> {
            ids.iter()
                .map(|&i| self.to_value(i, depth + 1, budget))
                .collect()
        };
        Ok(match &self.nodes[id] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(f) => Value::Float(*f),
            Node::Str(s) => Value::Str(s.clone()),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: &str) -> Value {
        Value::Str(x.into())
    }

    /// `{'a': [1, -300, 2**40, -2**63, 1.5, True, False, None, 'é'], 't': (1, (2, 3), ()),
    ///   'b': b'xy', 'd': OrderedDict(k=0)}` as CPython's own pickler writes it.
    fn expected() -> Value {
        Value::Dict(vec![
            (
                s("a"),
                Value::List(vec![
                    Value::Int(1),
                    Value::Int(-300),
                    Value::Int(1 << 40),
                    Value::Int(i64::MIN),
                    Value::Float(1.5),
                    Value::Bool(true),
                    Value::Bool(false),
                    Value::None,
                    s("é"),
                ]),
            ),
            (
                s("t"),
                Value::Tuple(vec![
                    Value::Int(1),
                    Value::Tuple(vec![Value::Int(2), Value::Int(3)]),
                    Value::Tuple(vec![]),
                ]),
            ),
            (s("b"), Value::Bytes(b"xy".to_vec())),
            (s("d"), Value::Dict(vec![(s("k"), Value::Int(0))])),
        ])
    }

    const CPYTHON_P2: &[u8] = b"\x80\x02\x7d\x71\x00\x28\x58\x01\x00\x00\x00\x61\x71\x01\x5d\x71\x02\x28\x4b\x01\x4a\xd4\xfe\xff\xff\x8a\x06\x00\x00\x00\x00\x00\x01\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x80\x47\x3f\xf8\x00\x00\x00\x00\x00\x00\x88\x89\x4e\x58\x02\x00\x00\x00\xc3\xa9\x71\x03\x65\x58\x01\x00\x00\x00\x74\x71\x04\x4b\x01\x4b\x02\x4b\x03\x86\x71\x05\x29\x87\x71\x06\x58\x01\x00\x00\x00\x62\x71\x07\x63\x5f\x63\x6f\x64\x65\x63\x73\x0a\x65\x6e\x63\x6f\x64\x65\x0a\x71\x08\x58\x02\x00\x00\x00\x78\x79\x71\x09\x58\x06\x00\x00\x00\x6c\x61\x74\x69\x6e\x31\x71\x0a\x86\x71\x0b\x52\x71\x0c\x58\x01\x00\x00\x00\x64\x71\x0d\x63\x63\x6f\x6c\x6c\x65\x63\x74\x69\x6f\x6e\x73\x0a\x4f\x72\x64\x65\x72\x65\x64\x44\x69\x63\x74\x0a\x71\x0e\x29\x52\x71\x0f\x58\x01\x00\x00\x00\x6b\x71\x10\x4b\x00\x73\x75\x2e";
    const CPYTHON_P4: &[u8] = b"\x80\x04\x95\x7b\x00\x00\x00\x00\x00\x00\x00\x7d\x94\x28\x8c\x01\x61\x94\x5d\x94\x28\x4b\x01\x4a\xd4\xfe\xff\xff\x8a\x06\x00\x00\x00\x00\x00\x01\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x80\x47\x3f\xf8\x00\x00\x00\x00\x00\x00\x88\x89\x4e\x8c\x02\xc3\xa9\x94\x65\x8c\x01\x74\x94\x4b\x01\x4b\x02\x4b\x03\x86\x94\x29\x87\x94\x8c\x01\x62\x94\x43\x02\x78\x79\x94\x8c\x01\x64\x94\x8c\x0b\x63\x6f\x6c\x6c\x65\x63\x74\x69\x6f\x6e\x73\x94\x8c\x0b\x4f\x72\x64\x65\x72\x65\x64\x44\x69\x63\x74\x94\x93\x94\x29\x52\x94\x8c\x01\x6b\x94\x4b\x00\x73\x75\x2e";

    #[test]
    fn cpython_protocol_2_and_4_streams_decode() {
        assert_eq!(unpickle(CPYTHON_P2).unwrap(), expected());
        assert_eq!(unpickle(CPYTHON_P4).unwrap(), expected());
        let mut p5 = CPYTHON_P4.to_vec();
        p5[1] = 5;
        assert_eq!(unpickle(&p5).unwrap(), expected());
    }

    #[test]
    fn parameter_wrapping_a_tensor_yields_the_tensor() {
        let p = b"\x80\x02ctorch._utils\n_rebuild_parameter\n(ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nHalfStorage\nX\x01\x00\x00\x007X\x03\x00\x00\x00cpuK\x04tQK\x00K\x04\x85K\x01\x85\x89ccollections\nOrderedDict\n)RtR\x88ccollections\nOrderedDict\n)RtR.";
        let Value::Tensor(t) = unpickle(p).unwrap() else {
            panic!("not a tensor")
        };
        assert_eq!(
            (t.storage.key.as_str(), t.dtype(), t.storage.numel),
            ("7", DType::F16, 4)
        );
        assert_eq!(
            (t.shape.as_slice(), t.stride.as_slice()),
            (&[4usize][..], &[1u64][..])
        );
    }

    #[test]
    fn repeated_keys_replace_like_a_dict() {
        let p =
            b"\x80\x02}(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00bK\x02X\x01\x00\x00\x00aK\x03u.";
        assert_eq!(
            unpickle(p).unwrap(),
            Value::Dict(vec![(s("a"), Value::Int(3)), (s("b"), Value::Int(2))])
        );
    }

    #[test]
    fn memo_refers_to_the_same_object() {
        // d = {}; memo it; fill it afterwards; the later BINGET must see the filled dict.
        let p = b"\x80\x02](}q\x00h\x00X\x01\x00\x00\x00kK\x01se.";
        let v = unpickle(p).unwrap();
        let d = Value::Dict(vec![(s("k"), Value::Int(1))]);
        assert_eq!(v, Value::List(vec![d.clone(), d]));
    }

    #[test]
    fn hostile_streams_are_errors() {
        let cases: &[(&[u8], &str)] = &[
            (b"\x80\x02]q\x00h\x00a.", "nesting"), // list containing itself
            (b"\x80\x02\xff", "opcode 0xff"),      // unknown opcode
            (b"\x80\x02K\x01", "before STOP"),     // no STOP
            (b"\x80\x02.", "underflow"),           // empty stack
            (b"\x80\x02h\x05.", "never stored"),   // undefined memo
            (b"\x80\x02X\xff\xff\xff\x7f", "exceeds the stream"), // length past the end
            (b"\x80\x02))R.", "not an allow-listed global"), // calling a tuple
            (b"\x80\x02ctorch\nFloatStorage\n)R.", "storage class"),
            (b"\x80\x02cbuiltins\nexec\n.", "builtins.exec"),
            (b"\x80\x02(K\x01K\x02(0t.", "underflow"), // POP through a MARK
            (b"\x80\x06.", "protocol 6"),
            (
                b"\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01.",
                "64 bits",
            ),
        ];
        for (p, want) in cases {
            let e = unpickle(p).unwrap_err().to_string();
            assert!(e.contains(want), "{p:?}: {e}");
        }
    }

    #[test]
    fn shared_subtrees_cannot_explode() {
        // Each level is a list holding the previous level twice: 2^40 nodes if copied naively.
        let mut p = b"\x80\x02]q\x00".to_vec();
        for _ in 0..40 {
            p.extend_from_slice(b"(h\x00h\x00lq\x00");
        }
        p.push(b'.');
        let e = unpickle(&p).unwrap_err().to_string();
        assert!(e.contains("too large"), "{e}");
    }
}
