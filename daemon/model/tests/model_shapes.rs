//! Configurations other than the fixtures' (memory off, other widths/heads/patch sizes, three
//! views, longer horizons) run end to end, and the shared-prefix cache stays exact for them.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use weaver_model::golden::max_abs_diff;
use weaver_model::weights::TensorSet;
use weaver_model::{
    imagine_and_score, ModelConfig, NoiseSource, PlanInputs, PlanSettings, WeaverModel, Workspace,
};

fn base_yaml() -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/fixtures/weaver-tiny-steer/config.yaml");
    std::fs::read_to_string(p).unwrap()
}

fn check(yaml: &str, batch: usize, horizon: usize) {
    let cfg = ModelConfig::from_yaml_str(yaml).unwrap();
    let model = WeaverModel::from_tensor_set(cfg, TensorSet::random(11, 24)).unwrap();
    let c = &model.cfg;
    let kpf = c.latent_per_frame();
    let wave = |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * f).sin()).collect() };
    let (mem, mem_s) = (
        wave(c.n_memory * kpf, 0.3),
        wave(c.n_memory * c.n_states, 0.2),
    );
    let (hist, hist_s) = (
        wave(c.n_history * kpf, 0.7),
        wave(c.n_history * c.n_states, 0.1),
    );
    let hist_a = wave(c.n_history * c.n_actions, 0.4);
    let task = wave(model.task_dim(), 0.9);
    let cand = wave(batch * horizon * c.n_actions, 0.05);
    let inputs = PlanInputs {
        memory_latents: &mem,
        memory_states: &mem_s,
        history_latents: &hist,
        history_states: &hist_s,
        history_actions: &hist_a,
        task: &task,
        candidate_actions: &cand,
        last_history_actions: None,
    };
    let mut ws = Workspace::with_uncached(&model, batch, horizon);
    let cancel = AtomicBool::new(false);
    let s = PlanSettings::from_config(c, batch, horizon);
    let mut out = Vec::new();
    for use_kv_cache in [true, false] {
        let r = imagine_and_score(
            &model,
            &mut ws,
            &inputs,
            &NoiseSource::Seeded(5),
            &PlanSettings { use_kv_cache, ..s },
            &cancel,
        )
        .unwrap();
        assert!(ws.rollout_latents().iter().all(|v| v.is_finite()));
        out.push((
            r.best,
            ws.rollout_latents().to_vec(),
            ws.advantages().to_vec(),
        ));
    }
    assert_eq!(out[0].0, out[1].0);
    let d = max_abs_diff(&out[0].1, &out[1].1);
    assert!(d <= 1e-5, "cached vs uncached {d} for\n{yaml}");
    assert!(max_abs_diff(&out[0].2, &out[1].2) <= 1e-5);
}

#[test]
fn memory_off_runs_and_the_cache_is_exact() {
    check(
        &base_yaml().replace("n_memory_frames: 6", "n_memory_frames: 0"),
        2,
        3,
    );
}

#[test]
fn other_width_heads_patch_size_and_a_third_view_run() {
    let yaml = base_yaml()
        .replace("n_embed: 64", "n_embed: 48")
        .replace("n_heads: 4", "n_heads: 2")
        .replace("spatial_size: 4", "spatial_size: 8")
        .replace(
            "  - exterior_1_left\n",
            "  - exterior_1_left\n  - exterior_2_left\n",
        )
        .replace("pyramid_schedule: linear", "pyramid_schedule: sigmoid")
        .replace("pyramid_stagger_width: 0", "pyramid_stagger_width: 1")
        .replace("n_layers: 10", "n_layers: 8")
        .replace("sprint_decoder_blocks: 2", "sprint_decoder_blocks: 1");
    let c = ModelConfig::from_yaml_str(&yaml).unwrap();
    assert_eq!(
        (c.views.len(), c.patches, c.features, c.head_dim),
        (3, 15, 1024, 24)
    );
    check(&yaml, 3, 2);
}

#[test]
fn a_long_horizon_beyond_the_training_context_runs() {
    check(&base_yaml().replace("val_steps: 4", "val_steps: 2"), 1, 15);
}
