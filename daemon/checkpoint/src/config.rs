//! The reference `config.yaml`: parsed once, re-emitted as JSON for safetensors metadata, and
//! mined for the architecture facts that fix the EMA parameter order.

use std::path::Path;

use serde::Serialize;

use crate::error::CheckpointError;
use crate::layout::{Dims, WeaverArch, MAX_BLOCKS, MAX_DIM};

/// VAE latent channels of the SD3 encoder; patch features = this × spatial_size².
const VAE_LATENT_CHANNELS: usize = 16;
/// Largest `im_encoder.spatial_size`: 16 × 256² = [`MAX_DIM`] patch features.
const MAX_SPATIAL_SIZE: usize = 256;
const _: () = assert!(VAE_LATENT_CHANNELS * MAX_SPATIAL_SIZE * MAX_SPATIAL_SIZE == MAX_DIM);

fn over_limit(field: &str, value: usize, limit: usize) -> CheckpointError {
    CheckpointError::LayoutLimit {
        field: field.into(),
        value: value as u64,
        limit,
    }
}

#[derive(Debug, Clone)]
pub struct ReferenceConfig {
    /// The configuration namespace (a `defaults:` wrapper already removed).
    pub yaml: serde_yaml::Value,
}

/// The reference config namespace of a parsed `config.yaml`, the one rule every reader of the
/// file uses (the converter, the model, the daemon writing its planner settings into it): the top
/// level, or the mapping under `defaults:` when that holds the `model` section (the reference
/// loader accepts both). YAML merge keys (`<<: *anchor`) are applied first, since serde would
/// otherwise drop the merged keys and let their defaults apply unseen. Both a top-level `model`
/// and one under `defaults:` is ambiguous (readers disagreed on which wins) and refused; a
/// `defaults:` list (Hydra's) is not a namespace and left alone.
pub fn namespace_mut(yaml: &mut serde_yaml::Value) -> Result<&mut serde_yaml::Value, String> {
    yaml.apply_merge()
        .map_err(|e| format!("YAML merge keys: {e}"))?;
    if !yaml.is_mapping() {
        return Err("top level is not a mapping".into());
    }
    let nested = yaml
        .get("defaults")
        .is_some_and(|d| d.is_mapping() && d.get("model").is_some());
    if !nested {
        return Ok(yaml);
    }
    if yaml.get("model").is_some() {
        return Err(
            "both the top level and `defaults:` hold a `model` section: keep one namespace".into(),
        );
    }
    yaml.get_mut("defaults")
        .ok_or_else(|| "`defaults:` vanished".to_string())
}

impl ReferenceConfig {
    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let text = std::fs::read_to_string(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text)
    }

    pub fn parse(text: &str) -> Result<Self, CheckpointError> {
        let mut yaml: serde_yaml::Value = serde_yaml::from_str(text)
            .map_err(|e| CheckpointError::Config(format!("invalid YAML: {e}")))?;
        let yaml = namespace_mut(&mut yaml)
            .map_err(CheckpointError::Config)?
            .clone();
        Ok(ReferenceConfig { yaml })
    }

    /// JSON in the layout Python's `json.dumps` produces (", " and ": " separators, key order
    /// kept), which is how the reference fixtures embed the config.
    pub fn to_json(&self) -> Result<String, CheckpointError> {
        let mut buf = Vec::new();
        let mut ser = serde_json::Serializer::with_formatter(&mut buf, PythonJson);
        self.yaml
            .serialize(&mut ser)
            .map_err(|e| CheckpointError::Config(format!("cannot express as JSON: {e}")))?;
        String::from_utf8(buf).map_err(|e| CheckpointError::Config(e.to_string()))
    }

    fn usize_at(&self, path: &[&str]) -> Result<Option<usize>, CheckpointError> {
        let Some(v) = path.iter().try_fold(&self.yaml, |v, k| v.get(k)) else {
            return Ok(None);
        };
        v.as_u64()
            .and_then(|n| usize::try_from(n).ok())
            .map(Some)
            .ok_or_else(|| {
                CheckpointError::Config(format!("{} is not a non-negative integer", path.join(".")))
            })
    }

    fn bool_at(&self, path: &[&str], default: bool) -> bool {
        path.iter()
            .try_fold(&self.yaml, |v, k| v.get(k))
            .and_then(|v| v.as_bool())
            .unwrap_or(default)
    }

    /// Architecture facts: `model.n_layers` ST blocks grouped into units of `n_spatial` + 1.
    pub fn arch(&self) -> Result<WeaverArch, CheckpointError> {
        let n_layers = self
            .usize_at(&["model", "n_layers"])?
            .ok_or_else(|| CheckpointError::Config("model.n_layers is missing".into()))?;
        let n_spatial = self.usize_at(&["model", "n_spatial"])?.unwrap_or(1);
        if n_layers > MAX_BLOCKS {
            return Err(over_limit("model.n_layers", n_layers, MAX_BLOCKS));
        }
        // A unit of n_spatial + 1 blocks must fit in n_layers ≤ MAX_BLOCKS.
        if n_spatial >= MAX_BLOCKS {
            return Err(over_limit("model.n_spatial", n_spatial, MAX_BLOCKS - 1));
        }
        let bpu = n_spatial + 1;
        if n_layers == 0 || n_layers.checked_rem(bpu) != Some(0) {
            return Err(CheckpointError::Config(format!(
                "model.n_layers = {n_layers} is not a multiple of n_spatial + 1 = {bpu}"
            )));
        }
        let keys = self
            .yaml
            .get("dataset")
            .and_then(|d| d.get("img_keys"))
            .and_then(|k| k.as_sequence())
            .ok_or_else(|| CheckpointError::Config("dataset.img_keys is missing".into()))?;
        let img_keys = keys
            .iter()
            .map(|k| {
                k.as_str().map(str::to_string).ok_or_else(|| {
                    CheckpointError::Config("dataset.img_keys holds a non-string".into())
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let spatial = self.usize_at(&["im_encoder", "spatial_size"])?;
        if let Some(s) = spatial.filter(|&s| s > MAX_SPATIAL_SIZE) {
            return Err(over_limit("im_encoder.spatial_size", s, MAX_SPATIAL_SIZE));
        }
        let arch = WeaverArch {
            img_keys,
            units: n_layers / bpu,
            blocks_per_unit: bpu,
            qk_norm: self.bool_at(&["model", "qk_norm"], true),
            sprint: self.bool_at(&["model", "use_sprint"], true),
            // The reference default is 6 memory frames.
            memory: self.usize_at(&["n_memory_frames"])?.is_none_or(|m| m > 0),
            dims: Dims {
                n_embed: self.usize_at(&["model", "n_embed"])?,
                n_heads: self.usize_at(&["model", "n_heads"])?,
                n_states: self.usize_at(&["dataset", "n_states"])?,
                n_actions: self.usize_at(&["dataset", "n_actions"])?,
                n_hidden: self.usize_at(&["model", "n_hidden"])?,
                patch_features: spatial.map(|s| VAE_LATENT_CHANNELS * s * s),
            },
        };
        arch.check_limits()?;
        Ok(arch)
    }
}

/// serde_json formatter matching Python's default `json.dumps` separators.
struct PythonJson;

impl serde_json::ser::Formatter for PythonJson {
    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "model:
  n_layers: 4
  n_spatial: 1
  n_embed: 64
  n_heads: 4
  n_hidden: 32
dataset:
  img_keys: [wrist_left, exterior_1_left]
  n_states: 8
  n_actions: 8
im_encoder:
  spatial_size: 2
";

    fn arch_of(text: &str) -> Result<WeaverArch, CheckpointError> {
        ReferenceConfig::parse(text)?.arch()
    }

    // Each of these overflowed the layout arithmetic (a panic in dev builds) or asked
    // `trainable` for billions of specs.
    #[test]
    fn sizes_beyond_the_layout_limits_are_refused() {
        for (from, to) in [
            ("n_spatial: 1", "n_spatial: 18446744073709551615"),
            ("n_layers: 4", "n_layers: 2000000000000"),
            ("spatial_size: 2", "spatial_size: 4294967296"),
            ("n_embed: 64", "n_embed: 4611686018427387904"),
            ("n_hidden: 32", "n_hidden: 4611686018427387904"),
            ("n_states: 8", "n_states: 4611686018427387904"),
        ] {
            let r = arch_of(&SMALL.replace(from, to));
            assert!(
                matches!(r, Err(CheckpointError::LayoutLimit { .. })),
                "{to}: {r:?}"
            );
        }
        let a = arch_of(SMALL).unwrap();
        assert_eq!((a.units, a.blocks_per_unit), (2, 2));
        a.trainable().unwrap();
    }
}
