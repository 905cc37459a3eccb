//! The torch side of the VM: the allow-listed globals, persistent storage ids and the fixed
//! builders `REDUCE` dispatches to. Nothing here calls anything named by the stream.

use std::collections::HashMap;
use std::sync::Arc;

use super::{Id, Node, Vm};
use crate::error::CheckpointError;
use crate::tensor::{DType, StorageRef, TensorRef};

/// The only callables a stream may reference.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    RebuildParameterWithState,
    CodecsEncode,
    StorageType(DType),
}

impl Global {
    pub(super) fn resolve(module: &str, name: &str) -> Option<Global> {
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

impl Vm<'_> {
    fn tuple_items(&self, id: Id, what: &str) -> Result<Vec<Id>, CheckpointError> {
        match &self.nodes[id] {
            Node::Tuple(t) => {
                self.count_work(t.len() * std::mem::size_of::<Id>())?;
                Ok(t.clone())
            }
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

    fn str(&self, id: Id, what: &str) -> Result<Arc<str>, CheckpointError> {
        match &self.nodes[id] {
            Node::Str(s, _) => Ok(s.clone()),
            _ => Err(self.err(format!("{what} is not a string"))),
        }
    }

    /// `('storage', <StorageType>, key, location, numel)` as written by torch's `persistent_id`.
    pub(super) fn persistent_storage(&self, pid: Id) -> Result<StorageRef, CheckpointError> {
        let t = self.tuple_items(pid, "persistent id")?;
        if t.len() != 5 || &*self.str(t[0], "persistent id tag")? != "storage" {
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

    pub(super) fn reduce(&self, func: Id, args: Id) -> Result<Node, CheckpointError> {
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
                // A new byte string each time, also for a memo reference to the same text.
                self.count_work(s.len())?;
                match &*enc {
                    "latin1" | "latin-1" => s
                        .chars()
                        .map(|c| {
                            u8::try_from(c as u32).map_err(|_| self.err("non-latin1 character"))
                        })
                        .collect::<Result<Vec<u8>, _>>()
                        .map(Node::Bytes),
                    "utf-8" | "utf8" => Ok(Node::Bytes(s.as_bytes().to_vec())),
                    other => Err(self.err(format!("_codecs.encode with encoding {other:?}"))),
                }
            }
            Global::StorageType(_) => Err(self.err("calling a storage class is not supported")),
        }
    }
}
