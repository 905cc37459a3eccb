//! The world model as `weaver-cuda` sees it: its dimensions (read off the resolved config and
//! the head weights), its tensors by reference name, and with the `cuda` feature the device
//! planner's setup. Shared by weaverd's CUDA backend and `weaver-golden`/`weaver-bench --backend cuda`.

use std::collections::HashMap;
use std::path::Path;

use weaver_cuda::ModelDims;

use weaver_model::weights::TensorSet;
use weaver_model::WeaverModel;

/// The dimensions `weaver-cuda` plans from, read off the resolved config and the head weights.
pub fn model_dims(model: &WeaverModel) -> ModelDims {
    config_dims(&model.cfg, model.weights.reward.embed(), model.task_dim())
}

/// [`model_dims`] without weights: the heads' embed width and the task vector length given.
pub fn config_dims(c: &weaver_model::ModelConfig, head_embed: usize, task_dim: usize) -> ModelDims {
    ModelDims {
        width: c.width,
        heads: c.n_heads,
        head_dim: c.head_dim,
        units: c.n_units,
        encoder_units: c.sprint_encoder_units,
        decoder_units: c.sprint_decoder_units,
        ffn_hidden: c.ffn_hidden,
        views: c.views.len(),
        patches: c.patches,
        features: c.features,
        rope_grid: c.rope_grid,
        n_states: c.n_states,
        n_actions: c.n_actions,
        n_history: c.n_history,
        n_memory: c.n_memory,
        head_hidden: c.head_hidden,
        head_embed,
        task_dim,
        discount: c.discount,
    }
}

/// Every tensor of a safetensors file by name, as f32 (what the device upload reads).
pub fn tensor_map(path: &Path) -> Result<HashMap<String, Vec<f32>>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let set = TensorSet::from_bytes(&bytes).map_err(|e| e.to_string())?;
    Ok(set
        .iter()
        .map(|(name, _, values)| (name.clone(), values.clone()))
        .collect())
}

/// The planner setup for `model` at `maxima` in `precision`, with the CPU's RoPE tables.
#[cfg(feature = "cuda")]
pub fn planner_setup(
    model: &WeaverModel,
    maxima: weaver_cuda::Maxima,
    precision: weaver_cuda::Precision,
) -> weaver_cuda::runtime::PlannerSetup {
    let (sp, tm) = model.rope_tables();
    weaver_cuda::runtime::PlannerSetup {
        dims: model_dims(model),
        views: model.cfg.views.clone(),
        maxima,
        precision,
        rope_spatial: (sp.cos.clone(), sp.sin.clone()),
        rope_temporal: (tm.cos.clone(), tm.sin.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use weaver_cuda::buffers::{BufferKind, BufferPlan};
    use weaver_cuda::{Maxima, Precision};

    // The dims read off the fixture's config and weights name exactly the fixture's tensors
    // (less the unused mask token) with their element counts.
    #[test]
    fn model_dims_of_the_tiny_fixture_cover_its_weights() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/fixtures/weaver-tiny-steer");
        let cfg = weaver_model::ModelConfig::from_yaml_file(dir.join("config.yaml")).unwrap();
        let model = WeaverModel::load(cfg, dir.join("model.safetensors")).unwrap();
        let d = model_dims(&model);
        assert_eq!(
            (d.width, d.patches, d.features, d.task_dim, d.head_embed),
            (64, 60, 256, 32, 64)
        );
        d.validate().unwrap();
        let tensors = tensor_map(&dir.join("model.safetensors")).unwrap();
        let views: Vec<&str> = model.cfg.views.iter().map(String::as_str).collect();
        let m = Maxima {
            batch: 2,
            horizon: 3,
            steps: 4,
            stagger: 0,
        };
        let plan = BufferPlan::new(&d, m, Precision::F32, &views);
        let weights: Vec<_> = plan
            .buffers
            .iter()
            .filter(|b| b.kind == BufferKind::Weights)
            .collect();
        assert_eq!(weights.len() + 1, tensors.len(), "all but wm.mask_token");
        for w in weights {
            assert_eq!(tensors[&w.name].len(), w.elems, "{}", w.name);
        }
    }
}
