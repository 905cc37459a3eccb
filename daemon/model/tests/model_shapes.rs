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

/// Smooth synthetic inputs of the lengths `model` expects for `batch` candidates of `horizon`.
struct WaveInputs {
    mem: Vec<f32>,
    mem_s: Vec<f32>,
    hist: Vec<f32>,
    hist_s: Vec<f32>,
    hist_a: Vec<f32>,
    task: Vec<f32>,
    cand: Vec<f32>,
}

impl WaveInputs {
    fn new(model: &WeaverModel, batch: usize, horizon: usize) -> Self {
        let c = &model.cfg;
        let kpf = c.latent_per_frame();
        let wave =
            |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * f).sin()).collect() };
        Self {
            mem: wave(c.n_memory * kpf, 0.3),
            mem_s: wave(c.n_memory * c.n_states, 0.2),
            hist: wave(c.n_history * kpf, 0.7),
            hist_s: wave(c.n_history * c.n_states, 0.1),
            hist_a: wave(c.n_history * c.n_actions, 0.4),
            task: wave(model.task_dim(), 0.9),
            cand: wave(batch * horizon * c.n_actions, 0.05),
        }
    }

    fn plan(&self) -> PlanInputs<'_> {
        PlanInputs {
            memory_latents: &self.mem,
            memory_states: &self.mem_s,
            history_latents: &self.hist,
            history_states: &self.hist_s,
            history_actions: &self.hist_a,
            task: &self.task,
            candidate_actions: &self.cand,
            last_history_actions: None,
        }
    }
}

fn check(yaml: &str, batch: usize, horizon: usize) {
    let cfg = ModelConfig::from_yaml_str(yaml).unwrap();
    let model = WeaverModel::from_tensor_set(cfg, TensorSet::random(11, 24)).unwrap();
    let c = &model.cfg;
    let owned = WaveInputs::new(&model, batch, horizon);
    let inputs = owned.plan();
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

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/weaver-tiny-steer")
}

/// The fixture's tensors with the critic's embedding narrowed from 64 to `e` (its first `e`
/// features, and the matching columns of its output MLP's input), the reward head untouched.
fn narrow_critic(e: usize, views: usize) -> TensorSet {
    let bytes = std::fs::read(fixture_dir().join("model.safetensors")).unwrap();
    let set = TensorSet::from_bytes(&bytes).unwrap();
    let full = 64;
    let tensors: Vec<(String, Vec<usize>, Vec<f32>)> = set
        .iter()
        .map(|(name, shape, values)| {
            let (name, shape, values) = (name.clone(), shape.clone(), values.clone());
            if !name.starts_with("critic.net.") {
                return (name, shape, values);
            }
            if name == "critic.net.out_prj.c_fc.weight" {
                // [hidden][(K + 3)·E]: keep the first e columns of each of the K + 3 segments.
                let (rows, cols) = (shape[0], shape[1]);
                assert_eq!(cols, (views + 3) * full);
                let kept: Vec<f32> = (0..rows)
                    .flat_map(|r| {
                        let row = &values[r * cols..(r + 1) * cols];
                        (0..views + 3)
                            .flat_map(move |s| row[s * full..s * full + e].to_vec())
                            .collect::<Vec<_>>()
                    })
                    .collect();
                return (name, vec![rows, (views + 3) * e], kept);
            }
            if name.starts_with("critic.net.inp_prj.") && shape[0] == full {
                // Everything that outputs E: the first e output features.
                let per_row: usize = shape[1..].iter().product();
                let mut s = shape.clone();
                s[0] = e;
                return (name, s, values[..e * per_row].to_vec());
            }
            (name, shape, values)
        })
        .collect();
    TensorSet::from_f32_tensors(tensors).unwrap()
}

// The reward and critic heads may have different embedding widths (the loader reads each off
// its own tensors): the narrower head must not panic on the task embedding buffer sized for the
// wider one, and the reward head's scores stay exactly those of the unchanged model.
#[test]
fn reward_and_critic_heads_of_different_widths_plan() {
    use weaver_model::golden::Fixture;
    let fx = Fixture::load(&fixture_dir()).unwrap();
    let cfg = fx.model.cfg.clone();
    let narrow =
        WeaverModel::from_tensor_set(cfg.clone(), narrow_critic(32, cfg.views.len())).unwrap();
    assert_eq!(
        (narrow.weights.reward.embed(), narrow.weights.critic.embed()),
        (64, 32)
    );
    let cancel = AtomicBool::new(false);
    let settings = fx.settings(true);
    let run = |model: &WeaverModel| {
        let mut ws = Workspace::new(model, fx.batch, fx.horizon);
        imagine_and_score(
            model,
            &mut ws,
            &fx.plan_inputs(),
            &fx.noise(),
            &settings,
            &cancel,
        )
        .unwrap();
        (ws.rewards().to_vec(), ws.values().to_vec())
    };
    let (r_full, v_full) = run(&fx.model);
    let (r_narrow, v_narrow) = run(&narrow);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&r_narrow),
        bits(&r_full),
        "the reward head is unchanged"
    );
    assert!(v_narrow.iter().all(|v| v.is_finite()));
    assert_ne!(bits(&v_narrow), bits(&v_full), "the critic is another one");
}

// A workspace belongs to the model shape it was sized for. Models that agree on width, latent
// size per frame, history and state size but not on tokens per frame or memory frames used to
// pass the check and index out of the buffers; now the call is refused with the typed error.
#[test]
fn a_workspace_of_another_model_shape_is_refused() {
    let base = base_yaml();
    let model = |yaml: &str| {
        WeaverModel::from_tensor_set(
            ModelConfig::from_yaml_str(yaml).unwrap(),
            TensorSet::random(3, 24),
        )
        .unwrap()
    };
    let a = model(&base);
    // spatial_size 2: 4× the patches at a quarter of the features each, so K·P·F is unchanged.
    let more_tokens = model(&base.replace("spatial_size: 4", "spatial_size: 2"));
    assert_eq!(more_tokens.cfg.latent_per_frame(), a.cfg.latent_per_frame());
    assert_ne!(more_tokens.cfg.tokens_per_frame(), a.cfg.tokens_per_frame());
    let more_memory = model(&base.replace("n_memory_frames: 6", "n_memory_frames: 8"));
    let cancel = AtomicBool::new(false);
    for other in [&more_tokens, &more_memory] {
        let oc = &other.cfg;
        // Inputs right for `other`: only the workspace is of another shape.
        let owned = WaveInputs::new(other, 2, 3);
        let inputs = owned.plan();
        let mut ws = Workspace::new(&a, 2, 3);
        let s = PlanSettings::from_config(oc, 2, 3);
        let got = imagine_and_score(
            other,
            &mut ws,
            &inputs,
            &NoiseSource::Seeded(1),
            &s,
            &cancel,
        );
        assert_eq!(
            got.unwrap_err(),
            weaver_model::ModelError::WorkspaceMismatch
        );
    }
}

// Settings a caller builds by hand are checked like the configuration: a thread count no
// machine has, and a schedule without Euler steps, are typed errors before any pass.
#[test]
fn absurd_thread_counts_and_degenerate_schedules_are_refused() {
    use weaver_model::golden::Fixture;
    use weaver_model::{ModelError, ScheduleKind};
    let fx = Fixture::load(&fixture_dir()).unwrap();
    let mut ws = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let cancel = AtomicBool::new(false);
    let run = |ws: &mut Workspace, s: PlanSettings| {
        imagine_and_score(&fx.model, ws, &fx.plan_inputs(), &fx.noise(), &s, &cancel)
    };
    let many = PlanSettings {
        threads: 1_000_000,
        ..fx.settings(true)
    };
    assert!(matches!(
        run(&mut ws, many),
        Err(ModelError::Setting {
            what: "threads",
            ..
        })
    ));
    assert_eq!(ws.threads(), 1, "nothing was spawned");
    for (schedule, field) in [
        (
            ScheduleKind::Power { power: 0.0 },
            "inference.pyramid_schedule_power",
        ),
        (
            ScheduleKind::Sigmoid {
                steepness: 0.0,
                center: 0.5,
            },
            "inference.pyramid_schedule_steepness",
        ),
        (
            ScheduleKind::Sigmoid {
                steepness: 5.0,
                center: f64::NAN,
            },
            "inference.pyramid_schedule_center",
        ),
    ] {
        let s = PlanSettings {
            schedule,
            ..fx.settings(true)
        };
        match run(&mut ws, s) {
            Err(ModelError::Schedule { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{schedule:?}: {other:?}"),
        }
    }
    run(&mut ws, fx.settings(true)).unwrap();
}
