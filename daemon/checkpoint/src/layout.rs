//! The WEAVER trainable-parameter layout: names in `WEAVER.parameters()` order (= the order of
//! `ema.shadow_params`, reference §10.4) and the shapes the config implies.
//!
//! The EMA list carries no names, so pairing it with names is only safe if the order is derived
//! independently of the list itself: here from the architecture (config), then cross-checked
//! against the named `model` state dict entry by entry.

use crate::error::CheckpointError;

/// Most ST blocks (units × blocks per unit, i.e. `model.n_layers`) a layout is derived for; the
/// released model has 32. Each block is 9 to 11 specs with formatted names.
pub const MAX_BLOCKS: usize = 4096;
/// Most views (`dataset.img_keys`); the released model has 2.
pub const MAX_VIEWS: usize = 64;
/// Largest width, head hidden width, state/action width and patch-feature count (released: 1536,
/// 512, 8, 8, 64); with it no product the layout forms can overflow.
pub const MAX_DIM: usize = 1 << 20;

fn over_limit(field: impl Into<String>, value: usize, limit: usize) -> CheckpointError {
    CheckpointError::LayoutLimit {
        field: field.into(),
        value: value as u64,
        limit,
    }
}

/// Architecture facts that determine parameter names, order and (partly) shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct WeaverArch {
    /// View names in `dataset.img_keys` order (ModuleDict registration order).
    pub img_keys: Vec<String>,
    /// BlockCausalDynamics units (`wm.self_attn_blocks.{i}`).
    pub units: usize,
    /// ST blocks per unit (`n_spatial` spatial + 1 temporal).
    pub blocks_per_unit: usize,
    pub qk_norm: bool,
    pub sprint: bool,
    /// Memory frames are on (`n_memory_frames > 0`): only then does the reference build the
    /// `wm.mem_inp_prj` projectors, so only then are they in the parameter order.
    pub memory: bool,
    /// Known dimensions; `None` where the config does not say (checked as "any").
    pub dims: Dims,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dims {
    /// Transformer width D (`model.n_embed`).
    pub n_embed: Option<usize>,
    pub n_heads: Option<usize>,
    pub n_states: Option<usize>,
    pub n_actions: Option<usize>,
    /// Reward/critic MLP hidden width (`model.n_hidden`).
    pub n_hidden: Option<usize>,
    /// Latent features per patch = 16 VAE channels × spatial_size².
    pub patch_features: Option<usize>,
}

/// One trainable parameter: its state-dict name and expected shape (`None` = not derivable).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub shape: Vec<Option<usize>>,
}

impl ParamSpec {
    pub fn matches(&self, shape: &[usize]) -> bool {
        self.shape.len() == shape.len()
            && self
                .shape
                .iter()
                .zip(shape)
                .all(|(e, &s)| e.is_none_or(|e| e == s))
    }

    fn fmt_shape(&self) -> String {
        let d: Vec<String> = self
            .shape
            .iter()
            .map(|d| d.map_or("?".into(), |d| d.to_string()))
            .collect();
        format!("({})", d.join(", "))
    }
}

/// Whether a state-dict name is one of the trainable WEAVER tensors a converter keeps: under
/// `wm.`/`rm.`/`critic.`, and not a buffer (torch buffers here are `_`-prefixed: `_base_rope_ids`,
/// `_rope_cos_table`, `_temporal_ids`). Frozen encoders (`im_encoder.`, `task_encoder.`) fail the prefix test.
pub fn is_trainable_name(name: &str) -> bool {
    let top_ok = ["wm.", "rm.", "critic."]
        .iter()
        .any(|p| name.starts_with(p));
    top_ok && !name.split('.').any(|c| c.starts_with('_'))
}

/// Removes wrappers torch adds when saving a DDP (`module.`) or compiled (`_orig_mod.`) model.
pub fn strip_wrapper_prefixes(name: &str) -> &str {
    let mut n = name;
    loop {
        if let Some(r) = n
            .strip_prefix("module.")
            .or_else(|| n.strip_prefix("_orig_mod."))
        {
            n = r;
        } else {
            return n;
        }
    }
}

impl WeaverArch {
    /// Infers names-level structure from a state dict's trainable names, for checkpoints that
    /// arrive without `config.yaml`. Shapes then come only from the state dict itself.
    pub fn infer(names: &[&str]) -> Result<Self, CheckpointError> {
        let mut units = 0usize;
        let mut bpu = 0usize;
        let mut img_keys: Vec<String> = Vec::new();
        let mut qk_norm = false;
        for n in names {
            if let Some(r) = n.strip_prefix("wm.self_attn_blocks.") {
                let mut it = r.split('.');
                let i = it.next().and_then(|s| s.parse::<usize>().ok());
                let j = it.nth(1).and_then(|s| s.parse::<usize>().ok());
                if let (Some(i), Some(j)) = (i, j) {
                    // Every unit and block below an index has its own named tensors, so an
                    // index at or past the name count cannot belong to a complete model.
                    if i >= names.len() {
                        return Err(over_limit(format!("unit index of {n}"), i, names.len()));
                    }
                    if j >= names.len() {
                        return Err(over_limit(format!("block index of {n}"), j, names.len()));
                    }
                    units = units.max(i + 1);
                    bpu = bpu.max(j + 1);
                }
                qk_norm |= r.ends_with("attn.q_norm.weight");
            } else if let Some(r) = n.strip_prefix("wm.inp_prj.") {
                if let Some(k) = r.strip_suffix(".weight") {
                    if !k.contains('.') && !img_keys.iter().any(|x| x == k) {
                        img_keys.push(k.to_string());
                    }
                }
            }
        }
        if units == 0 || img_keys.is_empty() {
            return Err(CheckpointError::Structure(
                "state dict has no wm.self_attn_blocks / wm.inp_prj views: not a WEAVER model"
                    .into(),
            ));
        }
        // Each block has at least 9 named tensors: more blocks than names cannot all be there.
        let blocks = units.saturating_mul(bpu);
        if blocks > names.len() {
            return Err(over_limit(
                "units × blocks per unit from the tensor names",
                blocks,
                names.len(),
            ));
        }
        let arch = WeaverArch {
            img_keys,
            units,
            blocks_per_unit: bpu,
            qk_norm,
            sprint: names.contains(&"wm.fusion_proj.weight"),
            memory: names.iter().any(|n| n.starts_with("wm.mem_inp_prj.")),
            dims: Dims::default(),
        };
        arch.check_limits()?;
        Ok(arch)
    }

    /// Refuses block counts, view counts and dimensions beyond [`MAX_BLOCKS`], [`MAX_VIEWS`] and
    /// [`MAX_DIM`]: [`Self::trainable`] formats names per block and multiplies dimensions.
    pub fn check_limits(&self) -> Result<(), CheckpointError> {
        let blocks = self.units.saturating_mul(self.blocks_per_unit);
        if blocks > MAX_BLOCKS {
            return Err(over_limit("units × blocks per unit", blocks, MAX_BLOCKS));
        }
        if self.img_keys.len() > MAX_VIEWS {
            return Err(over_limit(
                "dataset.img_keys count",
                self.img_keys.len(),
                MAX_VIEWS,
            ));
        }
        let d = &self.dims;
        for (field, v) in [
            ("model.n_embed", d.n_embed),
            ("model.n_heads", d.n_heads),
            ("dataset.n_states", d.n_states),
            ("dataset.n_actions", d.n_actions),
            ("model.n_hidden", d.n_hidden),
            (
                "patch features (16 × im_encoder.spatial_size²)",
                d.patch_features,
            ),
        ] {
            if let Some(v) = v.filter(|&v| v > MAX_DIM) {
                return Err(over_limit(field, v, MAX_DIM));
            }
        }
        Ok(())
    }

    /// All trainable parameters in `WEAVER.parameters()` order (reference §10.4); refused
    /// beyond [`Self::check_limits`].
    pub fn trainable(&self) -> Result<Vec<ParamSpec>, CheckpointError> {
        self.check_limits()?;
        let mul = |x: Option<usize>, k: usize| {
            x.map(|x| {
                x.checked_mul(k).ok_or_else(|| {
                    CheckpointError::Structure(format!("layout size {x} × {k} overflows"))
                })
            })
            .transpose()
        };
        let d = self.dims.n_embed;
        let hd = d.zip(self.dims.n_heads).and_then(|(d, h)| d.checked_div(h));
        // SwiGLU hidden = int(8/3 · D); c_fc emits both halves.
        let ffn = mul(d, 8)?.map(|d8| d8 / 3);
        let (d2, d3, ffn2) = (mul(d, 2)?, mul(d, 3)?, mul(ffn, 2)?);
        let concat = mul(d, self.img_keys.len() + 3)?;
        let f = self.dims.patch_features;
        let (s, a, hr) = (self.dims.n_states, self.dims.n_actions, self.dims.n_hidden);
        let mut out = Vec::new();
        let mut p = |name: String, shape: &[Option<usize>]| {
            out.push(ParamSpec {
                name,
                shape: shape.to_vec(),
            })
        };
        p("wm.mask_token".into(), &[Some(1), Some(1), d]);
        for i in 0..self.units {
            for j in 0..self.blocks_per_unit {
                let b = format!("wm.self_attn_blocks.{i}.blocks.{j}.");
                p(format!("{b}attn.qkv_proj.weight"), &[d3, d]);
                p(format!("{b}attn.out_proj.weight"), &[d, d]);
                p(format!("{b}attn.out_proj.bias"), &[d]);
                if self.qk_norm {
                    p(format!("{b}attn.q_norm.weight"), &[hd]);
                    p(format!("{b}attn.k_norm.weight"), &[hd]);
                }
                p(format!("{b}norm1.weight"), &[d]);
                p(format!("{b}norm2.weight"), &[d]);
                p(format!("{b}ffn.c_fc.weight"), &[ffn2, d]);
                p(format!("{b}ffn.c_fc.bias"), &[ffn2]);
                p(format!("{b}ffn.c_proj.weight"), &[d, ffn]);
                p(format!("{b}ffn.c_proj.bias"), &[d]);
            }
        }
        if self.sprint {
            p("wm.fusion_proj.weight".into(), &[d, d2]);
            p("wm.fusion_proj.bias".into(), &[d]);
        }
        p("wm.ln_f.weight".into(), &[d]);
        let projectors: &[&str] = if self.memory {
            &["wm.inp_prj", "wm.mem_inp_prj"]
        } else {
            &["wm.inp_prj"]
        };
        for proj in projectors {
            for k in &self.img_keys {
                p(format!("{proj}.{k}.weight"), &[d, f]);
                p(format!("{proj}.{k}.bias"), &[d]);
            }
            // The wm state/action MLPs' hidden width is not a config field: left unchecked.
            for (m, inp) in [("states", s), ("actions", a)] {
                p(format!("{proj}.{m}.c_fc.weight"), &[None, inp]);
                p(format!("{proj}.{m}.c_fc.bias"), &[None]);
                p(format!("{proj}.{m}.c_proj.weight"), &[d, None]);
                p(format!("{proj}.{m}.c_proj.bias"), &[d]);
            }
        }
        for k in &self.img_keys {
            p(format!("wm.out_prj.{k}.weight"), &[f, d]);
        }
        p("wm.out_prj.states.weight".into(), &[s, d]);
        for head in ["rm", "critic"] {
            let n = format!("{head}.net");
            for k in &self.img_keys {
                p(format!("{n}.inp_prj.{k}.weight"), &[d, f]);
                p(format!("{n}.inp_prj.{k}.bias"), &[d]);
            }
            // Task width comes from the text encoder (CLIP 768), not from the config.
            for (m, inp) in [("states", s), ("actions", a), ("task", None)] {
                p(format!("{n}.inp_prj.{m}.c_fc.weight"), &[hr, inp]);
                p(format!("{n}.inp_prj.{m}.c_fc.bias"), &[hr]);
                p(format!("{n}.inp_prj.{m}.c_proj.weight"), &[d, hr]);
                p(format!("{n}.inp_prj.{m}.c_proj.bias"), &[d]);
            }
            p(format!("{n}.out_prj.c_fc.weight"), &[hr, concat]);
            p(format!("{n}.out_prj.c_fc.bias"), &[hr]);
            p(format!("{n}.out_prj.c_proj.weight"), &[Some(1), hr]);
            p(format!("{n}.out_prj.c_proj.bias"), &[Some(1)]);
        }
        Ok(out)
    }

    /// Checks that `model` (trainable (name, shape) pairs in state-dict order) is exactly this
    /// layout: same names, same order, shapes consistent with the config.
    pub fn check_model(
        &self,
        model: &[(&str, &[usize])],
    ) -> Result<Vec<ParamSpec>, CheckpointError> {
        let spec = self.trainable()?;
        for (i, (sp, (name, shape))) in spec.iter().zip(model).enumerate() {
            if sp.name != *name {
                return Err(CheckpointError::Structure(format!(
                    "trainable tensor #{i} is {name} but the architecture puts {} there",
                    sp.name
                )));
            }
            if !sp.matches(shape) {
                return Err(CheckpointError::Structure(format!(
                    "{name} has shape {shape:?}, the config implies {}",
                    sp.fmt_shape()
                )));
            }
        }
        if spec.len() != model.len() {
            let extra = if model.len() > spec.len() {
                format!("first unexpected: {}", model[spec.len()].0)
            } else {
                format!("first missing: {}", spec[model.len()].name)
            };
            return Err(CheckpointError::Structure(format!(
                "the architecture has {} trainable tensors, the state dict {} ({extra})",
                spec.len(),
                model.len()
            )));
        }
        Ok(spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full_model() -> WeaverArch {
        WeaverArch {
            img_keys: vec!["wrist_left".into(), "exterior_1_left".into()],
            units: 16,
            blocks_per_unit: 2,
            qk_norm: true,
            sprint: true,
            memory: true,
            dims: Dims {
                n_embed: Some(1536),
                n_heads: Some(16),
                n_states: Some(8),
                n_actions: Some(8),
                n_hidden: Some(512),
                patch_features: Some(64),
            },
        }
    }

    /// Reference §10.4 indices for the released 1536-wide model (facts from the document).
    #[test]
    fn full_model_order_matches_reference_indices() {
        let s = full_model().trainable().unwrap();
        assert_eq!(s.len(), 423);
        assert_eq!(s[0].name, "wm.mask_token");
        assert_eq!(
            s[1].name,
            "wm.self_attn_blocks.0.blocks.0.attn.qkv_proj.weight"
        );
        assert_eq!(
            s[352].name,
            "wm.self_attn_blocks.15.blocks.1.ffn.c_proj.bias"
        );
        assert_eq!(s[353].name, "wm.fusion_proj.weight");
        assert_eq!(s[355].name, "wm.ln_f.weight");
        assert_eq!(s[356].name, "wm.inp_prj.wrist_left.weight");
        assert_eq!(s[368].name, "wm.mem_inp_prj.wrist_left.weight");
        assert_eq!(s[380].name, "wm.out_prj.wrist_left.weight");
        assert_eq!(s[382].name, "wm.out_prj.states.weight");
        assert_eq!(s[383].name, "rm.net.inp_prj.wrist_left.weight");
        assert_eq!(s[403].name, "critic.net.inp_prj.wrist_left.weight");
        assert_eq!(s[422].name, "critic.net.out_prj.c_proj.bias");
        // Shapes from §10.3.
        assert_eq!(s[1].shape, vec![Some(4608), Some(1536)]);
        assert_eq!(s[8].shape, vec![Some(8192), Some(1536)]);
        assert_eq!(s[10].shape, vec![Some(1536), Some(4096)]);
        assert_eq!(s[4].shape, vec![Some(96)]);
        assert!(s[401].matches(&[1, 512]));
        assert!(s[399].matches(&[512, 7680]));
    }

    #[test]
    fn trainable_filter_drops_buffers_and_encoders() {
        assert!(is_trainable_name("wm.ln_f.weight"));
        assert!(is_trainable_name("critic.net.out_prj.c_proj.bias"));
        assert!(!is_trainable_name("wm._base_rope_ids"));
        assert!(!is_trainable_name(
            "wm.self_attn_blocks.0.blocks.1._temporal_ids"
        ));
        assert!(!is_trainable_name(
            "wm.self_attn_blocks.0.blocks.0.attn._rope_cos_table"
        ));
        assert!(!is_trainable_name("im_encoder.vae.encoder.conv_in.weight"));
        assert!(!is_trainable_name(
            "task_encoder.text_encoder.text_model.embeddings.position_ids"
        ));
        assert_eq!(
            strip_wrapper_prefixes("module._orig_mod.wm.ln_f.weight"),
            "wm.ln_f.weight"
        );
    }

    #[test]
    fn check_model_reports_first_divergence() {
        let arch = full_model();
        let spec = arch.trainable().unwrap();
        let shapes: Vec<Vec<usize>> = spec
            .iter()
            .map(|p| p.shape.iter().map(|d| d.unwrap_or(512)).collect())
            .collect();
        let mut model: Vec<(&str, &[usize])> = spec
            .iter()
            .zip(&shapes)
            .map(|(p, s)| (p.name.as_str(), s.as_slice()))
            .collect();
        // The two view projections have identical shapes: only the names catch a swap.
        model.swap(356, 358);
        let e = arch.check_model(&model).unwrap_err().to_string();
        assert!(e.contains("#356"), "{e}");
        model.swap(356, 358);
        model.pop();
        let e = arch.check_model(&model).unwrap_err().to_string();
        assert!(
            e.contains("first missing: critic.net.out_prj.c_proj.bias"),
            "{e}"
        );
    }

    // One tensor name (about 50 pickle bytes) fixed the unit count: 4e9 units made `trainable`
    // build 8.8e10 specs, and an index of u64::MAX overflowed `i + 1`.
    #[test]
    fn unit_and_block_indices_from_names_are_bounded() {
        for name in [
            "wm.self_attn_blocks.4000000000.blocks.0.norm1.weight",
            "wm.self_attn_blocks.18446744073709551615.blocks.0.norm1.weight",
            "wm.self_attn_blocks.0.blocks.18446744073709551615.norm1.weight",
            "wm.self_attn_blocks.0.blocks.4000000000.norm1.weight",
        ] {
            let r = WeaverArch::infer(&[name, "wm.inp_prj.wrist_left.weight"]);
            assert!(
                matches!(r, Err(CheckpointError::LayoutLimit { .. })),
                "{name}: {r:?}"
            );
        }
        // The released layout still infers back from its own names.
        let spec = full_model().trainable().unwrap();
        let names: Vec<&str> = spec.iter().map(|p| p.name.as_str()).collect();
        let arch = WeaverArch::infer(&names).unwrap();
        assert_eq!((arch.units, arch.blocks_per_unit), (16, 2));
        assert_eq!(arch.trainable().unwrap().len(), spec.len());
    }

    // `trainable` is public: an architecture built by hand is bounded too, before any name is
    // formatted or dimension multiplied.
    #[test]
    fn trainable_refuses_layouts_beyond_the_limits() {
        let mut huge = full_model();
        huge.units = 1 << 40;
        assert!(matches!(
            huge.trainable(),
            Err(CheckpointError::LayoutLimit { .. })
        ));
        let mut wide = full_model();
        wide.dims.n_embed = Some(usize::MAX / 2);
        assert!(matches!(
            wide.trainable(),
            Err(CheckpointError::LayoutLimit { .. })
        ));
        let mut edge = full_model();
        edge.units = MAX_BLOCKS / 2;
        edge.dims.n_embed = Some(MAX_DIM);
        assert_eq!(
            edge.trainable().unwrap().len(),
            423 + 22 * (MAX_BLOCKS / 2 - 16)
        );
    }
}
