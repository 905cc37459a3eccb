//! Checking the port against a folder in the fixture layout (`shared/fixtures/README.md`):
//! `config.yaml`, `model.safetensors`, `inputs.safetensors`, `expected.safetensors`, optionally
//! `trace.safetensors`. Used by `weaver-golden` and the fixture tests; not on the hot path.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;

use safetensors::SafeTensors;
use weaver_checkpoint::tensor::{decode_le_f32, DType};

use super::forward::TapPoint;
use super::plan::{
    evaluate_uncached, imagine_and_score, ForwardInputs, NoiseSource, PlanInputs, PlanSettings,
};
use super::{ModelConfig, WeaverModel, Workspace};

/// Tolerance on `forward.*` (README).
pub const TOL_FORWARD: f32 = 1e-4;
/// Tolerance on `rollout.*`, `rewards`, `values`, `advantages` (README).
pub const TOL_ROLLOUT: f32 = 2e-4;

/// A tensor read from a fixture file, as f32 (integers widened).
#[derive(Debug, Clone)]
pub struct Tensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// Read every tensor of a safetensors file as f32.
pub fn read_tensors(path: &Path) -> Result<BTreeMap<String, Tensor>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = BTreeMap::new();
    for (name, v) in st.tensors() {
        let d = v.data();
        let data: Vec<f32> = match DType::from_safetensors(v.dtype()) {
            Some(dtype @ (DType::F32 | DType::I64)) => {
                decode_le_f32(dtype, d).expect("f32 and i64 decode")
            }
            _ => return Err(format!("{name}: unsupported dtype {:?}", v.dtype())),
        };
        out.insert(
            name,
            Tensor {
                shape: v.shape().to_vec(),
                data,
            },
        );
    }
    Ok(out)
}

/// Interleave per-view tensors [A][P][F] (one per view) into [A][K][P][F].
fn interleave(views: &[&Tensor], per_view: usize) -> Vec<f32> {
    let a = views[0].data.len() / per_view;
    let mut out = Vec::with_capacity(a * per_view * views.len());
    for i in 0..a {
        for v in views {
            out.extend_from_slice(&v.data[i * per_view..(i + 1) * per_view]);
        }
    }
    out
}

/// Split [A][K][P][F] back into per-view slices' values for view k.
fn view_of(data: &[f32], k: usize, n_views: usize, per_view: usize) -> Vec<f32> {
    let a = data.len() / (per_view * n_views);
    let mut out = Vec::with_capacity(a * per_view);
    for i in 0..a {
        let at = (i * n_views + k) * per_view;
        out.extend_from_slice(&data[at..at + per_view]);
    }
    out
}

/// Max |a − b| (infinite if lengths differ or a value is non-finite): the shared
/// [`weaver_checkpoint::compare::max_abs_error`], as f32.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    weaver_checkpoint::compare::max_abs_error(a, b) as f32
}

/// One compared tensor.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// Expected tensor name.
    pub name: String,
    /// Max absolute error.
    pub max_abs: f32,
    /// Tolerance it must meet.
    pub tol: f32,
    /// Expected values compared (the expected tensor's element count).
    pub values: usize,
}

impl Comparison {
    /// Within tolerance?
    pub fn ok(&self) -> bool {
        self.max_abs <= self.tol
    }
}

/// Everything `weaver-golden` prints.
#[derive(Debug, Clone)]
pub struct GoldenReport {
    /// Per expected tensor.
    pub comparisons: Vec<Comparison>,
    /// best from the cached run.
    pub best: usize,
    /// best in `expected.safetensors`.
    pub expected_best: usize,
    /// Max |cached − uncached| rollout difference of the port itself.
    pub cached_vs_uncached: f32,
    /// Expected tensors used as inputs of the comparison rather than compared (`forward.tau`,
    /// `best`); together with `comparisons` they are every key of `expected.safetensors`.
    pub used_as_inputs: Vec<String>,
}

impl GoldenReport {
    /// All tensors within tolerance and the same best index.
    pub fn passed(&self) -> bool {
        self.best == self.expected_best && self.comparisons.iter().all(Comparison::ok)
    }
}

/// A fixture folder loaded into memory.
pub struct Fixture {
    /// The model.
    pub model: WeaverModel,
    /// `inputs.safetensors`.
    pub inputs: BTreeMap<String, Tensor>,
    /// `expected.safetensors`.
    pub expected: BTreeMap<String, Tensor>,
    /// Candidates B.
    pub batch: usize,
    /// Imagined frames h.
    pub horizon: usize,
    /// Interleaved [M][K][P][F] memory, [n_h][K][P][F] history, [B][T][K][P][F] noise.
    memory: Vec<f32>,
    history: Vec<f32>,
    noise: Vec<f32>,
}

fn get<'a>(m: &'a BTreeMap<String, Tensor>, name: &str) -> Result<&'a Tensor, String> {
    m.get(name).ok_or_else(|| format!("tensor {name} missing"))
}

impl Fixture {
    /// Load `config.yaml`, `model.safetensors`, `inputs.safetensors`, `expected.safetensors`.
    pub fn load(dir: &Path) -> Result<Self, String> {
        let cfg =
            ModelConfig::from_yaml_file(dir.join("config.yaml")).map_err(|e| e.to_string())?;
        let model =
            WeaverModel::load(cfg, dir.join("model.safetensors")).map_err(|e| e.to_string())?;
        let inputs = read_tensors(&dir.join("inputs.safetensors"))?;
        let expected = read_tensors(&dir.join("expected.safetensors"))?;
        let c = &model.cfg;
        let ca = get(&inputs, "candidate_actions")?;
        let (batch, horizon) = (ca.shape[0], ca.shape[1]);
        let pf = c.patches * c.features;
        let views = |prefix: &str| -> Result<Vec<f32>, String> {
            let ts: Vec<&Tensor> = c
                .views
                .iter()
                .map(|v| get(&inputs, &format!("{prefix}.{v}")))
                .collect::<Result<_, _>>()?;
            Ok(interleave(&ts, pf))
        };
        let memory = if c.n_memory > 0 {
            views("memory")?
        } else {
            Vec::new()
        };
        let history = views("context")?;
        let noise = views("noise")?;
        Ok(Self {
            model,
            inputs,
            expected,
            batch,
            horizon,
            memory,
            history,
            noise,
        })
    }

    fn input(&self, name: &str) -> &[f32] {
        self.inputs.get(name).map_or(&[], |t| t.data.as_slice())
    }

    /// Plan inputs borrowed from the fixture.
    pub fn plan_inputs(&self) -> PlanInputs<'_> {
        PlanInputs {
            memory_latents: &self.memory,
            memory_states: self.input("memory.states"),
            history_latents: &self.history,
            history_states: self.input("context.states"),
            history_actions: self.input("history_actions"),
            task: self.input("task"),
            candidate_actions: self.input("candidate_actions"),
            last_history_actions: None,
        }
    }

    /// The fixture's noise draws.
    pub fn noise(&self) -> NoiseSource<'_> {
        NoiseSource::Explicit {
            latents: &self.noise,
            states: self.input("noise.states"),
        }
    }

    /// Settings of the fixture (config S, w, schedule; B and h from the inputs).
    pub fn settings(&self, use_kv_cache: bool) -> PlanSettings {
        PlanSettings {
            use_kv_cache,
            ..PlanSettings::from_config(&self.model.cfg, self.batch, self.horizon)
        }
    }

    /// Main-frame inputs of the `forward.*` evaluation for candidates `b0 .. b0 + nb`: history
    /// clean, future = noise, actions = history + candidate actions.
    pub fn forward_main(&self, b0: usize, nb: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let c = &self.model.cfg;
        let (kpf, ns, na, nh, h) = (
            c.latent_per_frame(),
            c.n_states,
            c.n_actions,
            c.n_history,
            self.horizon,
        );
        let t = nh + h;
        let (mut lat, mut st, mut act) = (Vec::new(), Vec::new(), Vec::new());
        let nstates = self.input("noise.states");
        for b in b0..b0 + nb {
            lat.extend_from_slice(&self.history);
            lat.extend_from_slice(&self.noise[(b * t + nh) * kpf..(b + 1) * t * kpf]);
            st.extend_from_slice(self.input("context.states"));
            st.extend_from_slice(&nstates[(b * t + nh) * ns..(b + 1) * t * ns]);
            act.extend_from_slice(self.input("history_actions"));
            act.extend_from_slice(&self.input("candidate_actions")[b * h * na..(b + 1) * h * na]);
        }
        (lat, st, act)
    }
}

fn compare_views(
    out: &mut Vec<Comparison>,
    fx: &Fixture,
    prefix: &str,
    lat: &[f32],
    states: &[f32],
    tol: f32,
) -> Result<(), String> {
    let c = &fx.model.cfg;
    for (k, v) in c.views.iter().enumerate() {
        let name = format!("{prefix}.{v}");
        let want = get(&fx.expected, &name)?;
        let got = view_of(lat, k, c.views.len(), c.patches * c.features);
        out.push(Comparison {
            name,
            max_abs: max_abs_diff(&got, &want.data),
            tol,
            values: want.data.len(),
        });
    }
    let name = format!("{prefix}.states");
    let want = get(&fx.expected, &name)?;
    out.push(Comparison {
        name,
        max_abs: max_abs_diff(states, &want.data),
        tol,
        values: want.data.len(),
    });
    Ok(())
}

/// Fails on any key of `file` that is not in `checked`: a fixture check must not skip what it
/// was given (a renamed or extra tensor would otherwise pass unnoticed).
fn require_all_checked<'a>(
    file: &str,
    keys: impl Iterator<Item = &'a String>,
    checked: &[&str],
) -> Result<(), String> {
    let unchecked: Vec<&str> = keys
        .map(String::as_str)
        .filter(|k| !checked.contains(k))
        .collect();
    if unchecked.is_empty() {
        Ok(())
    } else {
        Err(format!("{file}: tensors {unchecked:?} were not compared"))
    }
}

/// Run a fixture folder end to end and compare with `expected.safetensors`.
pub fn run_golden(dir: &Path, threads: usize) -> Result<GoldenReport, String> {
    let fx = Fixture::load(dir)?;
    let model = &fx.model;
    let mut ws = Workspace::with_uncached(model, fx.batch, fx.horizon);
    let cancel = AtomicBool::new(false);
    let mut comparisons = Vec::new();

    // Required: without it the forward comparison would silently not run.
    let tau = get(&fx.expected, "forward.tau")?;
    {
        let (lat, st, act) = fx.forward_main(0, fx.batch);
        let fin = ForwardInputs {
            memory_latents: &fx.memory,
            memory_states: fx.input("memory.states"),
            latents: &lat,
            states: &st,
            actions: &act,
            tau: &tau.data,
            batch: fx.batch,
            frames: model.cfg.n_history + fx.horizon,
        };
        evaluate_uncached(model, &mut ws, &fin, threads, &cancel, None)
            .map_err(|e| e.to_string())?;
        let (vl, vs) = ws.velocities();
        let (vl, vs) = (vl.to_vec(), vs.to_vec());
        compare_views(&mut comparisons, &fx, "forward", &vl, &vs, TOL_FORWARD)?;
    }

    let inputs = fx.plan_inputs();
    let noise = fx.noise();
    let unc = imagine_and_score(
        model,
        &mut ws,
        &inputs,
        &noise,
        &PlanSettings {
            threads,
            ..fx.settings(false)
        },
        &cancel,
    )
    .map_err(|e| e.to_string())?;
    let _ = unc;
    let (ul, us) = (ws.rollout_latents().to_vec(), ws.rollout_states().to_vec());
    compare_views(
        &mut comparisons,
        &fx,
        "rollout_uncached",
        &ul,
        &us,
        TOL_ROLLOUT,
    )?;

    let scores = imagine_and_score(
        model,
        &mut ws,
        &inputs,
        &noise,
        &PlanSettings {
            threads,
            ..fx.settings(true)
        },
        &cancel,
    )
    .map_err(|e| e.to_string())?;
    let (cl, cs) = (ws.rollout_latents().to_vec(), ws.rollout_states().to_vec());
    compare_views(&mut comparisons, &fx, "rollout", &cl, &cs, TOL_ROLLOUT)?;
    for (name, got) in [
        ("rewards", ws.rewards()),
        ("values", ws.values()),
        ("advantages", ws.advantages()),
    ] {
        let want = get(&fx.expected, name)?;
        comparisons.push(Comparison {
            name: name.into(),
            max_abs: max_abs_diff(got, &want.data),
            tol: TOL_ROLLOUT,
            values: want.data.len(),
        });
    }
    let expected_best = get(&fx.expected, "best")?
        .data
        .first()
        .copied()
        .unwrap_or(-1.0) as usize;
    let cached_vs_uncached = max_abs_diff(&cl, &ul).max(max_abs_diff(&cs, &us));
    let used_as_inputs = vec!["forward.tau".to_string(), "best".to_string()];
    let checked: Vec<&str> = comparisons
        .iter()
        .map(|c| c.name.as_str())
        .chain(used_as_inputs.iter().map(String::as_str))
        .collect();
    require_all_checked("expected.safetensors", fx.expected.keys(), &checked)?;
    Ok(GoldenReport {
        comparisons,
        best: scores.best,
        expected_best,
        cached_vs_uncached,
        used_as_inputs,
    })
}

/// Max error per `trace.*` tensor for candidate 0's `forward.*` evaluation, in trunk order. Every
/// tensor of `trace.safetensors` must be tapped exactly once: an untapped one is an error, a tap
/// with no reference tensor gets an infinite error.
pub fn run_trace(dir: &Path) -> Result<Vec<(String, f32)>, String> {
    let fx = Fixture::load(dir)?;
    let trace = read_tensors(&dir.join("trace.safetensors"))?;
    let model = &fx.model;
    let tau = get(&fx.expected, "forward.tau")?;
    let t = model.cfg.n_history + fx.horizon;
    let (lat, st, act) = fx.forward_main(0, 1);
    let mut ws = Workspace::with_uncached(model, 1, fx.horizon);
    let fin = ForwardInputs {
        memory_latents: &fx.memory,
        memory_states: fx.input("memory.states"),
        latents: &lat,
        states: &st,
        actions: &act,
        tau: &tau.data[..t],
        batch: 1,
        frames: t,
    };
    let mut errs: Vec<(String, f32)> = Vec::new();
    let mem_rows = model.cfg.n_memory * model.cfg.tokens_per_frame() * model.cfg.width;
    let mut tap = |p: TapPoint, x: &[f32]| {
        let name = match p {
            TapPoint::TokensIn => "trace.tokens.in".to_string(),
            TapPoint::Spatial(i) => format!("trace.bcd{i}.spatial.out"),
            TapPoint::Temporal(i) => format!("trace.bcd{i}.temporal.out"),
            TapPoint::Fusion => "trace.fusion.out".to_string(),
            TapPoint::LnF => "trace.ln_f.out".to_string(),
        };
        if p == TapPoint::TokensIn {
            if let Some(m) = trace.get("trace.memory_tokens") {
                errs.push((
                    "trace.memory_tokens".into(),
                    max_abs_diff(&x[..mem_rows], &m.data),
                ));
            }
        }
        let e = trace
            .get(&name)
            .map_or(f32::INFINITY, |w| max_abs_diff(x, &w.data));
        errs.push((name, e));
    };
    let cancel = AtomicBool::new(false);
    evaluate_uncached(model, &mut ws, &fin, 1, &cancel, Some(&mut tap))
        .map_err(|e| e.to_string())?;
    let tapped: Vec<&str> = errs.iter().map(|(n, _)| n.as_str()).collect();
    require_all_checked("trace.safetensors", trace.keys(), &tapped)?;
    if let Some(twice) = tapped
        .iter()
        .enumerate()
        .find_map(|(i, n)| tapped[..i].contains(n).then_some(n))
    {
        return Err(format!("trace tensor {twice} tapped more than once"));
    }
    Ok(errs)
}
