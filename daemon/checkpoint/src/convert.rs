//! Conversion of reference checkpoints to named safetensors (the logic behind `weaver-convert`).
//!
//! Two inputs are recognised: a training checkpoint (`{model, optimizer, ema, step}`), of which
//! only the trainable WEAVER tensors are kept (optionally replaced by their EMA shadows), and a plain
//! state dict such as the action adapter's `.pth`, which is written whole.

use std::borrow::Cow;
use std::collections::HashMap;
use std::io::{Read, Seek};
use std::path::Path;

use crate::archive::TorchArchive;
use crate::config::ReferenceConfig;
use crate::error::CheckpointError;
use crate::layout::{is_trainable_name, strip_wrapper_prefixes, WeaverArch};
use crate::tensor::{DType, Tensor, TensorRef};

/// Element type of the written tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutDType {
    F32,
    BF16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvertOptions {
    /// Write `ema.shadow_params` under the trainable names instead of the raw weights.
    pub ema: bool,
    pub dtype: OutDType,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    /// `torch.save({model, optimizer, ema, step})` from the reference training code.
    TrainingCheckpoint,
    /// A bare `state_dict()` (e.g. the adapter weights).
    StateDict,
}

/// The result of a conversion, ready to write.
#[derive(Debug)]
pub struct Conversion {
    pub kind: SourceKind,
    /// Written tensors in source (state-dict) order.
    pub tensors: Vec<(String, Tensor)>,
    /// Source entries not written: frozen encoders, buffers, non-float tensors.
    pub dropped: Vec<String>,
    pub config: Option<ReferenceConfig>,
    pub used_ema: bool,
}

impl Conversion {
    /// Total element count of the written tensors.
    pub fn parameters(&self) -> usize {
        self.tensors.iter().map(|(_, t)| t.numel()).sum()
    }

    /// safetensors `__metadata__`: the fixtures' `format`/`config` keys plus which weights these are.
    pub fn metadata(&self) -> Result<HashMap<String, String>, CheckpointError> {
        let mut m = HashMap::new();
        m.insert("format".to_string(), "weaver-state-dict".to_string());
        let weights = match (self.kind, self.used_ema) {
            (SourceKind::StateDict, _) => "state_dict",
            (_, true) => "ema",
            (_, false) => "model",
        };
        m.insert("weights".to_string(), weights.to_string());
        if let Some(c) = &self.config {
            m.insert("config".to_string(), c.to_json()?);
        }
        Ok(m)
    }

    pub fn write_safetensors(&self, path: &Path) -> Result<(), CheckpointError> {
        let views = self.tensors.iter().map(|(n, t)| (n.as_str(), StView(t)));
        // Write beside the target and rename, so a failed write never leaves a truncated model
        // under the name the daemon loads.
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".partial");
        let tmp = std::path::PathBuf::from(tmp);
        let res = safetensors::serialize_to_file(views, Some(self.metadata()?), &tmp)
            .map_err(|e| CheckpointError::Safetensors(format!("writing {}: {e}", tmp.display())))
            .and_then(|()| {
                std::fs::rename(&tmp, path).map_err(|source| CheckpointError::Io {
                    path: path.to_path_buf(),
                    source,
                })
            });
        if res.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        res
    }

    /// Human-readable summary for the CLI.
    pub fn summary(&self) -> String {
        let mut dtypes: Vec<&str> = self.tensors.iter().map(|(_, t)| t.dtype.name()).collect();
        dtypes.sort_unstable();
        dtypes.dedup();
        let mut s = format!(
            "source: {}{}\ntensors: {}\nparameters: {}\ndtype: {}\n",
            match self.kind {
                SourceKind::TrainingCheckpoint => "training checkpoint",
                SourceKind::StateDict => "plain state dict",
            },
            if self.used_ema {
                " (EMA shadow weights)"
            } else {
                ""
            },
            self.tensors.len(),
            self.parameters(),
            dtypes.join(","),
        );
        if !self.dropped.is_empty() {
            let mut groups: Vec<(String, usize)> = Vec::new();
            for d in &self.dropped {
                let g = if d.starts_with("im_encoder.") || d.starts_with("task_encoder.") {
                    d.split('.').next().unwrap_or(d).to_string()
                } else {
                    d.clone()
                };
                match groups.iter_mut().find(|(n, _)| *n == g) {
                    Some((_, c)) => *c += 1,
                    None => groups.push((g, 1)),
                }
            }
            let list: Vec<String> = groups.iter().map(|(g, c)| format!("{g} ({c})")).collect();
            s.push_str(&format!("dropped: {}\n", list.join(", ")));
        }
        if let Some(c) = &self.config {
            if let Ok(a) = c.arch() {
                s.push_str(&format!(
                    "config: n_embed {:?}, n_heads {:?}, {} BCD units x {} blocks, views {:?}\n",
                    a.dims.n_embed.unwrap_or(0),
                    a.dims.n_heads.unwrap_or(0),
                    a.units,
                    a.blocks_per_unit,
                    a.img_keys
                ));
            }
        }
        s
    }
}

struct StView<'a>(&'a Tensor);

impl safetensors::View for StView<'_> {
    fn dtype(&self) -> safetensors::Dtype {
        use safetensors::Dtype as S;
        match self.0.dtype {
            DType::F32 => S::F32,
            DType::BF16 => S::BF16,
            DType::F16 => S::F16,
            DType::F64 => S::F64,
            DType::I64 => S::I64,
            DType::I32 => S::I32,
            DType::I16 => S::I16,
            DType::I8 => S::I8,
            DType::U8 => S::U8,
            DType::Bool => S::BOOL,
        }
    }
    fn shape(&self) -> &[usize] {
        &self.0.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.0.data)
    }
    fn data_len(&self) -> usize {
        self.0.data.len()
    }
}

/// Converts the file at `input`, using `config.yaml` beside it when present.
pub fn convert_file(input: &Path, opts: &ConvertOptions) -> Result<Conversion, CheckpointError> {
    let cfg_path = input.with_file_name("config.yaml");
    let config = if cfg_path.is_file() {
        Some(ReferenceConfig::load(&cfg_path)?)
    } else {
        None
    };
    let mut ar = TorchArchive::open(input)?;
    convert_archive(&mut ar, config, opts)
}

/// Converts an opened archive; `config` fixes the architecture (else it is inferred from names).
pub fn convert_archive<R: Read + Seek>(
    ar: &mut TorchArchive<R>,
    config: Option<ReferenceConfig>,
    opts: &ConvertOptions,
) -> Result<Conversion, CheckpointError> {
    let is_checkpoint = ar
        .root()
        .get("model")
        .is_some_and(|m| m.as_dict().is_some());
    let mut conv = if is_checkpoint {
        convert_checkpoint(ar, config, opts)?
    } else {
        if opts.ema {
            return Err(CheckpointError::EmaMismatch(
                "--ema needs a training checkpoint with `model` and `ema` entries; this is a plain state dict"
                    .into(),
            ));
        }
        Conversion {
            kind: SourceKind::StateDict,
            tensors: ar.state_dict(&[])?,
            dropped: Vec::new(),
            config,
            used_ema: false,
        }
    };
    let target = match opts.dtype {
        OutDType::F32 => DType::F32,
        OutDType::BF16 => DType::BF16,
    };
    for (name, t) in &mut conv.tensors {
        // Already in the target type: keep the bytes (no copy of a multi-GB model).
        if !t.dtype.is_float() || t.dtype == target {
            continue;
        }
        *t = match opts.dtype {
            OutDType::F32 => t.to_f32(),
            OutDType::BF16 => t.to_bf16(),
        }
        .map_err(|e| CheckpointError::bad_tensor(name.clone(), e.to_string()))?;
    }
    Ok(conv)
}

fn convert_checkpoint<R: Read + Seek>(
    ar: &mut TorchArchive<R>,
    config: Option<ReferenceConfig>,
    opts: &ConvertOptions,
) -> Result<Conversion, CheckpointError> {
    let mut kept: Vec<(String, TensorRef)> = Vec::new();
    let mut dropped = Vec::new();
    for (name, t) in ar.named_tensor_refs(&["model"])? {
        let n = strip_wrapper_prefixes(&name);
        if is_trainable_name(n) && t.dtype().is_float() {
            kept.push((n.to_string(), t));
        } else {
            dropped.push(name);
        }
    }
    let names: Vec<&str> = kept.iter().map(|(n, _)| n.as_str()).collect();
    let arch = match &config {
        Some(c) => c.arch()?,
        None => WeaverArch::infer(&names)?,
    };
    let model: Vec<(&str, &[usize])> = kept
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice()))
        .collect();
    arch.check_model(&model)?;

    let tensors = if opts.ema {
        let ema = ema_refs(ar, &kept)?;
        let loaded = ar.load_many(ema.iter())?;
        kept.into_iter().map(|(n, _)| n).zip(loaded).collect()
    } else {
        let loaded = ar.load_many(kept.iter().map(|(_, t)| t))?;
        kept.into_iter().map(|(n, _)| n).zip(loaded).collect()
    };
    Ok(Conversion {
        kind: SourceKind::TrainingCheckpoint,
        tensors,
        dropped,
        config,
        used_ema: opts.ema,
    })
}

/// `ema.shadow_params`, checked to pair one-to-one (count, shape, float dtype) with `kept`,
/// which is already verified to be the architecture's parameter order.
fn ema_refs<R: Read + Seek>(
    ar: &TorchArchive<R>,
    kept: &[(String, TensorRef)],
) -> Result<Vec<TensorRef>, CheckpointError> {
    let v = ar
        .root()
        .get_path(&["ema", "shadow_params"])
        .ok_or_else(|| {
            CheckpointError::EmaMismatch("checkpoint has no ema.shadow_params".into())
        })?;
    let list = v.as_list().ok_or_else(|| {
        CheckpointError::EmaMismatch(format!("shadow_params is a {}, not a list", v.kind()))
    })?;
    if list.len() != kept.len() {
        return Err(CheckpointError::EmaMismatch(format!(
            "{} shadow tensors but the architecture has {} trainable parameters",
            list.len(),
            kept.len()
        )));
    }
    list.iter()
        .zip(kept)
        .enumerate()
        .map(|(i, (v, (name, m)))| {
            let t = v.as_tensor().ok_or_else(|| {
                CheckpointError::EmaMismatch(format!("shadow_params[{i}] is a {}", v.kind()))
            })?;
            if t.shape != m.shape {
                return Err(CheckpointError::EmaMismatch(format!(
                    "shadow_params[{i}] has shape {:?} but parameter {name} has {:?}",
                    t.shape, m.shape
                )));
            }
            if !t.dtype().is_float() {
                return Err(CheckpointError::EmaMismatch(format!(
                    "shadow_params[{i}] ({name}) is {}, not floating point",
                    t.dtype().name()
                )));
            }
            Ok(t.clone())
        })
        .collect()
}
