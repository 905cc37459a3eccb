//! `--backend cuda` of weaver-golden and weaver-bench (feature `cuda`).
//!
//! **Never run on a GPU**: written and compiled where none was available. `tools/gpu-check.sh`
//! runs both on a GPU machine; its first run is this code's first execution.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use weaver_cuda::runtime::{gemm_roofline, CudaPlanner, DecisionInputs, PlannerSetup};
use weaver_cuda::weights::{weight_specs, WeightRole};
use weaver_cuda::{Maxima, Precision};
use weaver_decision::cuda::{config_dims, planner_setup, tensor_map};
use weaver_model::cost::{decision_flops, dominant_gemm};
use weaver_model::golden::{max_abs_diff, Fixture, TOL_ROLLOUT};
use weaver_model::heads::argmax_first;
use weaver_model::rope::{spatial_table, temporal_table};
use weaver_model::sampler::{schedule_rows, schedule_tau, GaussianRng};
use weaver_model::{ModelConfig, NoiseSource};

/// Scores of one fixture on the device.
#[derive(Debug, Clone)]
pub struct DeviceScores {
    /// Rewards [B][T].
    pub rewards: Vec<f32>,
    /// Values [B][T].
    pub values: Vec<f32>,
    /// Advantages [B].
    pub advantages: Vec<f32>,
    /// argmax advantage (first on ties).
    pub best: usize,
}

/// Runs the fixture's decision (its inputs, noise, config S/w/schedule) on the device.
pub fn fixture_scores(
    fx: &Fixture,
    dir: &Path,
    precision: Precision,
) -> Result<DeviceScores, String> {
    let c = &fx.model.cfg;
    let (b, h) = (fx.batch, fx.horizon);
    let maxima = Maxima {
        batch: b,
        horizon: h,
        steps: c.val_steps,
        stagger: c.stagger,
    };
    let tensors = tensor_map(&dir.join("model.safetensors"))?;
    let mut planner = CudaPlanner::new(planner_setup(&fx.model, maxima, precision), &|n| {
        tensors.get(n).cloned()
    })
    .map_err(|e| e.to_string())?;
    let (kpf, ns, nh) = (c.latent_per_frame(), c.n_states, c.n_history);
    let t = nh + h;
    let NoiseSource::Explicit { latents, states } = fx.noise() else {
        return Err("fixture noise is explicit".into());
    };
    // Fixture noise is [B][n_h + h][…]; the device reads the future slots only, [B][h][…].
    let mut nl = Vec::with_capacity(b * h * kpf);
    let mut nst = Vec::with_capacity(b * h * ns);
    for bi in 0..b {
        nl.extend_from_slice(&latents[(bi * t + nh) * kpf..(bi + 1) * t * kpf]);
        nst.extend_from_slice(&states[(bi * t + nh) * ns..(bi + 1) * t * ns]);
    }
    let rows = schedule_rows(c.val_steps, c.stagger, h);
    let mut schedule = Vec::with_capacity(rows * h);
    for m in 0..rows {
        for i in 0..h {
            schedule.push(schedule_tau(c.schedule, c.val_steps, c.stagger, m, i));
        }
    }
    let inp = fx.plan_inputs();
    let d = DecisionInputs {
        memory_latents: inp.memory_latents,
        memory_states: inp.memory_states,
        history_latents: inp.history_latents,
        history_states: inp.history_states,
        history_actions: inp.history_actions,
        task: inp.task,
        candidate_actions: inp.candidate_actions,
        noise_latents: &nl,
        noise_states: &nst,
        schedule: &schedule,
        batch: b,
        evaluations: rows - 1,
    };
    let s = planner
        .decide(&d, &AtomicBool::new(false))
        .map_err(|e| e.to_string())?;
    Ok(DeviceScores {
        rewards: s.rewards.to_vec(),
        values: s.values.to_vec(),
        advantages: s.advantages.to_vec(),
        best: argmax_first(s.advantages),
    })
}

/// `weaver-golden --backend cuda`: f32 must meet the CPU's rollout tolerance on rewards, values
/// and advantages and pick the expected candidate; bf16 reports its error against the fixture
/// and against the device f32 run and must pick the same candidate. Returns the exit code.
pub fn golden(dir: &Path, precision: Precision) -> Result<bool, String> {
    let fx = Fixture::load(dir)?;
    let want = |name: &str| -> Result<Vec<f32>, String> {
        fx.expected
            .get(name)
            .map(|t| t.data.clone())
            .ok_or_else(|| format!("expected tensor {name} missing"))
    };
    let expected_best = want("best")?.first().copied().unwrap_or(-1.0) as usize;
    let got = fixture_scores(&fx, dir, precision)?;
    println!("fixture {} (cuda, {precision:?})", dir.display());
    let mut ok = got.best == expected_best;
    let reference = if precision == Precision::Bf16 {
        Some(fixture_scores(&fx, dir, Precision::F32)?)
    } else {
        None
    };
    for (name, v, r) in [
        (
            "rewards",
            &got.rewards,
            reference.as_ref().map(|x| &x.rewards),
        ),
        ("values", &got.values, reference.as_ref().map(|x| &x.values)),
        (
            "advantages",
            &got.advantages,
            reference.as_ref().map(|x| &x.advantages),
        ),
    ] {
        let e = max_abs_diff(v, &want(name)?);
        match r {
            None => {
                let pass = e <= TOL_ROLLOUT;
                ok &= pass;
                println!(
                    "  {name:12} max abs {e:.3e}  tol {TOL_ROLLOUT:.0e}  {}",
                    if pass { "ok" } else { "FAIL" }
                );
            }
            Some(r) => println!(
                "  {name:12} max abs vs fixture {e:.3e}, vs device f32 {:.3e} (bf16: reported)",
                max_abs_diff(v, r)
            ),
        }
    }
    if let Some(r) = &reference {
        ok &= r.best == got.best;
        println!(
            "  best {} (device f32 {}, expected {expected_best})",
            got.best, r.best
        );
    } else {
        println!("  best {} (expected {expected_best})", got.best);
    }
    println!("{}", if ok { "PASS" } else { "FAIL" });
    Ok(ok)
}

/// The released configuration (doc table) from the tiny fixture's config.yaml text.
pub fn full_config(tiny_yaml: &str) -> Result<ModelConfig, String> {
    let text = tiny_yaml
        .replace("n_embed: 64", "n_embed: 1536")
        .replace("n_heads: 4", "n_heads: 16")
        .replace("n_layers: 10", "n_layers: 32")
        .replace("n_hidden: 48", "n_hidden: 512")
        .replace("spatial_size: 4", "spatial_size: 2");
    let c = ModelConfig::from_yaml_str(&text).map_err(|e| e.to_string())?;
    if (c.width, c.n_heads, c.n_units, c.patches, c.features) != (1536, 16, 16, 240, 64) {
        return Err("full config does not resolve to the released shape".into());
    }
    Ok(c)
}

/// Random weights at the plan's shapes (uniform, scaled 1/√fan-in; norms 1), deterministic.
fn random_weight(name: &str, shape: &[usize], role: WeightRole) -> Vec<f32> {
    let n: usize = shape.iter().product();
    if role == WeightRole::Vector {
        let norm = name.contains("norm") || name.ends_with("ln_f.weight");
        return vec![if norm { 1.0 } else { 0.0 }; n];
    }
    let scale = 1.0 / (shape[1] as f32).sqrt();
    let mut rng = GaussianRng::new(name.len() as u64 * 0x9e37 + n as u64);
    let mut v = vec![0.0f32; n];
    rng.fill(&mut v[..n.min(4096)]);
    // Tile the first 4096 draws (drawing 929 M normals would take longer than the bench).
    for i in 4096..n {
        v[i] = v[i % 4096];
    }
    v.iter_mut().for_each(|x| *x *= scale);
    v
}

/// One bench row.
#[derive(Debug, Clone)]
pub struct BenchRow {
    /// Candidates.
    pub batch: usize,
    /// Median ms per decision.
    pub ms: f64,
    /// Fastest decision [ms].
    pub ms_min: f64,
    /// Analytic GFLOP per decision (the CPU's cost model).
    pub gflop: f64,
    /// Achieved TFLOP/s.
    pub tflops: f64,
    /// cuBLASLt bf16 roofline at the dominant shape [TFLOP/s], measured in this run.
    pub roofline: f64,
    /// (m, k, n) of the dominant GEMM.
    pub dominant: (usize, usize, usize),
}

/// `weaver-bench --backend cuda --config full`: random weights at the released shape.
pub fn bench(
    tiny_yaml: &str,
    batches: &[usize],
    horizon: usize,
    steps: usize,
    runs: usize,
    precision: Precision,
) -> Result<Vec<BenchRow>, String> {
    let cfg = full_config(tiny_yaml)?;
    let dims = config_dims(&cfg, cfg.width, 768);
    let maxima = Maxima {
        batch: batches.iter().copied().max().unwrap_or(1),
        horizon,
        steps,
        stagger: 0,
    };
    let (sp, tm) = (spatial_table(&cfg), temporal_table(&cfg));
    let setup = PlannerSetup {
        dims: dims.clone(),
        views: cfg.views.clone(),
        maxima,
        precision,
        rope_spatial: (sp.cos, sp.sin),
        rope_temporal: (tm.cos, tm.sin),
    };
    let specs = weight_specs(
        &dims,
        &cfg.views.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let mut planner = CudaPlanner::new(setup, &|name| {
        specs
            .iter()
            .find(|s| s.name == name)
            .map(|s| random_weight(name, &s.shape, s.role))
    })
    .map_err(|e| e.to_string())?;
    let kpf = cfg.latent_per_frame();
    let wave = |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| ((i as f32) * f).sin()).collect() };
    let (bm, h) = (maxima.batch, horizon);
    let mem_lat = wave(cfg.n_memory * kpf, 0.37);
    let mem_st = wave(cfg.n_memory * cfg.n_states, 0.11);
    let hist_lat = wave(cfg.n_history * kpf, 0.23);
    let hist_st = wave(cfg.n_history * cfg.n_states, 0.19);
    let hist_act = wave(cfg.n_history * cfg.n_actions, 0.07);
    let task = wave(768, 0.5);
    let cand = wave(bm * h * cfg.n_actions, 0.29);
    let mut nl = vec![0.0f32; bm * h * kpf];
    let mut nst = vec![0.0f32; bm * h * cfg.n_states];
    GaussianRng::new(7).fill(&mut nl);
    GaussianRng::new(8).fill(&mut nst);
    let rows = schedule_rows(steps, 0, h);
    let schedule: Vec<f32> = (0..rows)
        .flat_map(|m| (0..h).map(move |i| (m, i)))
        .map(|(m, i)| schedule_tau(cfg.schedule, steps, 0, m, i))
        .collect();
    let cancel = AtomicBool::new(false);
    let mut out = Vec::new();
    for &b in batches {
        let d = DecisionInputs {
            memory_latents: &mem_lat,
            memory_states: &mem_st,
            history_latents: &hist_lat,
            history_states: &hist_st,
            history_actions: &hist_act,
            task: &task,
            candidate_actions: &cand[..b * h * cfg.n_actions],
            noise_latents: &nl[..b * h * kpf],
            noise_states: &nst[..b * h * cfg.n_states],
            schedule: &schedule,
            batch: b,
            evaluations: rows - 1,
        };
        let mut times = Vec::new();
        for run in 0..=runs.max(1) {
            let t0 = Instant::now();
            let s = planner.decide(&d, &cancel).map_err(|e| e.to_string())?;
            if s.advantages.iter().any(|a| !a.is_finite()) {
                return Err(format!("non-finite advantages at B = {b}"));
            }
            if run > 0 {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let ms = times[times.len() / 2];
        let gflop = decision_flops(&cfg, b, h, steps, 0) / 1e9;
        let (m, k, n) = dominant_gemm(&cfg, b, h);
        let roofline = gemm_roofline(m, n, k, Precision::Bf16, 0.5).map_err(|e| e.to_string())?;
        out.push(BenchRow {
            batch: b,
            ms,
            ms_min: times[0],
            gflop,
            tflops: gflop / ms,
            roofline,
            dominant: (m, k, n),
        });
    }
    Ok(out)
}
