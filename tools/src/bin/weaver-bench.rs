//! weaver-bench: time one planning decision (cached path, seeded noise, the daemon's anytime
//! groups) on the CPU port and set it against a faer GEMM roofline measured in the same run: one
//! product of the decision's whole future pass at its dominant shape (B·h·N rows, width in, FFN
//! hidden out), split over the threads by faer. The model makes the same FLOPs as many smaller
//! products inside its own pool, so the ratio says how far the decision is from what faer's GEMM
//! alone reaches on this machine, not from the model's own calls.
//!
//! Configs: `tiny` (the weaver-tiny-steer fixture model) and `cpu-small` (width 192, 4 heads,
//! 10 ST blocks, spatial_size 4 → 60 patches/view, memory 6/5, history 2, h 3, S 4, random weights).
//! Prints a table, or with `--json` one JSON object per (config, batch) line.
//!
//! `--reference-cmd` adds the alternative: the PyTorch port of the reference planner
//! (`tools/reference/weaver_ref.py serve`, see `tools::reference`), given the same weights,
//! inputs and thread count, timed alternately with ours in the same run (`reference_ms`,
//! `speedup` = reference / ours). Its first decision gets the noise ours had in the warm-up, and
//! the line reports how far the two decisions' advantages are apart and whether they pick the
//! same candidate. Each line also says how much of our CPUs (the affinity mask) the rest of the
//! machine used over its timed runs and over the roofline (`other_cores`,
//! `roofline_other_cores`, from /proc) and whether that was little enough to compare (`quiet`):
//! load does not slow the arms alike, since torch's OpenMP threads spin on a contended core where
//! ours park, so a disturbed run overstates the speed-up.
//!
//! Each line also carries the FMA peak of the same threads (`fma_peak_gflops`, independent FMA
//! chains in registers, `tools::peak`) and the decision's share of it (`peak_ratio`): the
//! machine's ceiling, where the roofline is faer's. `--kernels` times the trunk's linear layers
//! one at a time (panel kernel and faer, one call as a future pass makes it, one thread)
//! against that peak.
//!
//! `--backend cuda --config full` (a build with `--features cuda`, on a GPU): the released
//! shape (width 1536, 16 units, 240 patches/view) with random weights, h 3, S 4, B from
//! `--batch`: ms per decision, GFLOP, TFLOP/s and the ratio to a cuBLASLt bf16 GEMM roofline
//! at the decision's dominant shape measured in the same run.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use clap::Parser;
use faer::Par;
use tools::cpuload::{own_cpu_ms, LoadWindow, OtherLoad};
use tools::peak::{fma_peak_gflops, probe_layers, roofline};
use tools::reference::{agreement, write_plan_inputs, write_weights, JobDir, ReferenceArm};
use weaver_model::cost::{decision_flops, dominant_gemm};
use weaver_model::sampler::GaussianRng;
use weaver_model::weights::{NamedTensor, TensorSet};
use weaver_model::{
    imagine_and_score, imagine_in_groups, GroupControl, ModelConfig, NoiseSource, PlanInputs,
    PlanSettings, WeaverModel, Workspace,
};

#[derive(Parser, Debug)]
#[command(about = "Benchmark one WEAVER planning decision on CPU")]
struct Args {
    /// `tiny`, `cpu-small` or `all`.
    #[arg(long, default_value = "all")]
    config: String,
    /// Batch sizes B (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    batch: Vec<usize>,
    /// Timed runs per batch after one warm-up (median reported).
    #[arg(long, default_value_t = 7)]
    runs: usize,
    /// Threads (GEMMs and attention); 0 or not given: one per CPU of the process's affinity,
    /// as the daemon's `worker_threads = 0` (the roofline then runs on as many).
    #[arg(long)]
    threads: Option<usize>,
    /// One JSON object per line instead of a table.
    #[arg(long)]
    json: bool,
    /// Candidates imagined per group (anytime planning); default: the daemon's group size
    /// (`ANYTIME_GROUP`, what weaverd runs); 0: the whole batch at once.
    #[arg(long, default_value_t = weaver_model::plan::ANYTIME_GROUP)]
    group: usize,
    /// Skip the GEMM roofline and the FMA peak (faster; for profiling runs).
    #[arg(long)]
    no_roofline: bool,
    /// Instead of decisions: time each trunk linear layer, one call as a future pass makes it,
    /// on the model's panel kernel and on faer, one thread, against this core's FMA peak, in
    /// interleaved rounds (`tools::peak`).
    #[arg(long)]
    kernels: bool,
    /// `cpu` (default) or `cuda` (only `--config full`; a build with `--features cuda`).
    #[arg(long, default_value = "cpu", value_parser = tools::Backend::parse)]
    backend: tools::Backend,
    /// Precision of the cuda backend (`bf16` or `f32`).
    #[arg(long, default_value = "bf16")]
    precision: String,
    /// Command that starts the PyTorch reference arm, e.g.
    /// `"target/weaver-torch-venv/bin/python tools/reference/weaver_ref.py serve"` (run by
    /// `sh -c`; `--config`, `--weights` and `--threads` are appended).
    #[arg(long)]
    reference_cmd: Option<String>,
    /// Longest wait for any one answer of the reference (its start included) [s]; past it the
    /// reference is killed and the bench fails.
    #[arg(long, default_value_t = 600)]
    reference_timeout_s: u64,
    /// Folder of the tiny model (`config.yaml`, `model.safetensors`), whose config `cpu-small`
    /// widens: the copy shipped in the repository.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/weaver-tiny-steer"))]
    tiny_dir: PathBuf,
}

const HORIZON: usize = 3;
/// A line is `quiet` when the rest of the machine used less than this share of one of our CPUs
/// over its timed runs and over its roofline. Load does not slow the two arms alike (libgomp's threads spin on a contended core,
/// ours park), so only quiet lines compare them.
const QUIET_OTHER_CORES: f64 = 0.05;
const STEPS: usize = 4;
/// Interleaved rounds of `--kernels` (the best of each measurement is kept).
const KERNEL_ROUNDS: usize = 5;

fn cpu_small_yaml(tiny_yaml: &str) -> String {
    tiny_yaml.replace("n_embed: 64", "n_embed: 192")
}

fn cpu_small_config(tiny_yaml: &str) -> Result<ModelConfig, String> {
    let c = ModelConfig::from_yaml_str(&cpu_small_yaml(tiny_yaml)).map_err(|e| e.to_string())?;
    if (
        c.width,
        c.n_heads,
        c.n_units * 2,
        c.patches,
        c.n_memory,
        c.t_memory,
        c.n_history,
    ) != (192, 4, 10, 60, 6, 5, 2)
    {
        return Err("cpu-small config does not resolve to the specified shape".into());
    }
    Ok(c)
}

/// A benchmark model and where the reference arm finds the same one.
struct Loaded {
    model: WeaverModel,
    /// The config as the reference reads it.
    yaml: String,
    /// The weights file, or the random weights to write for the reference.
    weights: Weights,
}

enum Weights {
    File(PathBuf),
    Random(Vec<NamedTensor>),
}

fn load(name: &str, args: &Args) -> Result<Loaded, String> {
    let path = args.tiny_dir.join("config.yaml");
    let yaml = std::fs::read_to_string(&path)
        .map_err(|e| format!("{}: {e} (--tiny-dir names the folder)", path.display()))?;
    match name {
        "tiny" => {
            let c = ModelConfig::from_yaml_str(&yaml).map_err(|e| e.to_string())?;
            let file = args.tiny_dir.join("model.safetensors");
            let model = WeaverModel::load(c, &file).map_err(|e| e.to_string())?;
            Ok(Loaded {
                model,
                yaml,
                weights: Weights::File(file),
            })
        }
        "cpu-small" => {
            let c = cpu_small_config(&yaml)?;
            let tensors = TensorSet::random_tensors(0x5eed, 32, &c).map_err(|e| e.to_string())?;
            let set = TensorSet::from_f32_tensors(tensors.clone()).map_err(|e| e.to_string())?;
            let model = WeaverModel::from_tensor_set(c, set).map_err(|e| e.to_string())?;
            Ok(Loaded {
                model,
                yaml: cpu_small_yaml(&yaml),
                weights: Weights::Random(tensors),
            })
        }
        other => Err(format!("unknown config {other}")),
    }
}

/// The reference arm of one config: its process and the folder of the files it reads.
struct Reference {
    arm: ReferenceArm,
    job: JobDir,
}

fn start_reference(
    cmd: &str,
    name: &str,
    loaded: &Loaded,
    threads: usize,
    timeout: std::time::Duration,
) -> Result<Reference, String> {
    let job = JobDir::new(name)?;
    let yaml = job.path().join("config.yaml");
    std::fs::write(&yaml, &loaded.yaml).map_err(|e| format!("{}: {e}", yaml.display()))?;
    let weights = match &loaded.weights {
        Weights::File(f) => f.clone(),
        Weights::Random(tensors) => {
            let f = job.path().join("model.safetensors");
            write_weights(&f, tensors)?;
            f
        }
    };
    let arm = ReferenceArm::start(cmd, &yaml, &weights, threads, timeout)?;
    Ok(Reference { arm, job })
}

fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    xs[xs.len() / 2]
}

#[cfg(feature = "cuda")]
fn run_cuda(args: &Args) -> std::process::ExitCode {
    let fail = |e: String| {
        eprintln!("weaver-bench: cuda backend: {e}");
        std::process::ExitCode::from(2)
    };
    let precision = match weaver_cuda::Precision::parse(&args.precision) {
        Ok(p) => p,
        Err(e) => return fail(e.to_string()),
    };
    let yaml = match std::fs::read_to_string(args.tiny_dir.join("config.yaml")) {
        Ok(y) => y,
        Err(e) => return fail(e.to_string()),
    };
    let rows = match tools::cuda::bench(&yaml, &args.batch, HORIZON, STEPS, args.runs, precision) {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    if !args.json {
        println!(
            "{:6} {:>3} {:>5} {:>10} {:>9} {:>9} {:>8} {:>9} {:>6}",
            "config", "B", "prec", "ms_median", "ms_min", "gflop", "tflops", "roofline", "ratio"
        );
    }
    for r in rows {
        let ratio = r.tflops / r.roofline;
        let (m, k, n) = r.dominant;
        if args.json {
            println!(
                "{{\"config\":\"full\",\"backend\":\"cuda\",\"precision\":\"{}\",\"batch\":{},\"ms_median\":{:.3},\"ms_min\":{:.3},\"gflop\":{:.1},\"tflops\":{:.2},\"roofline_tflops\":{:.2},\"ratio\":{ratio:.3},\"dominant_gemm\":[{m},{k},{n}]}}",
                args.precision, r.batch, r.ms, r.ms_min, r.gflop, r.tflops, r.roofline
            );
        } else {
            println!(
                "{:6} {:>3} {:>5} {:>10.2} {:>9.2} {:>9.1} {:>8.2} {:>9.2} {ratio:>6.2}",
                "full", r.batch, args.precision, r.ms, r.ms_min, r.gflop, r.tflops, r.roofline
            );
        }
    }
    std::process::ExitCode::SUCCESS
}

#[cfg(not(feature = "cuda"))]
fn run_cuda(_: &Args) -> std::process::ExitCode {
    eprintln!("weaver-bench: {}", tools::CUDA_NOT_BUILT);
    std::process::ExitCode::from(2)
}

/// What one batch size's runs measured.
struct BatchTiming {
    /// Our decision's wall time per timed run [ms].
    ms: Vec<f64>,
    /// Process CPU time per timed run [ms].
    cpu_ms: Vec<f64>,
    /// The reference arm's, when it runs.
    reference: Option<ReferenceTiming>,
    /// What else ran on the machine over the timed runs (both arms), if `/proc` tells.
    other: Option<OtherLoad>,
}

struct ReferenceTiming {
    /// Wall time per timed run [ms].
    ms: Vec<f64>,
    /// Its process's CPU time per timed run [ms].
    cpu_ms: Vec<f64>,
    /// Largest |ours − reference| advantage in the warm-up decision (same noise).
    max_abs_advantage_diff: f64,
    /// Whether that decision picked the same candidate.
    same_best: bool,
}

/// One warm-up and `runs` timed decisions of ours, each followed by one of the reference. The
/// warm-up uses drawn noise written with the inputs, so that the reference's first decision
/// sees exactly ours; the timed runs draw seeded noise on the spot, as the daemon does.
#[allow(clippy::too_many_arguments)]
fn time_batch(
    model: &WeaverModel,
    ws: &mut Workspace,
    inputs: &PlanInputs<'_>,
    s: &PlanSettings,
    group: Option<usize>,
    runs: usize,
    mut reference: Option<&mut Reference>,
) -> Result<BatchTiming, String> {
    let c = &model.cfg;
    let b = s.batch;
    let slots = c.n_history + HORIZON;
    let cancel = AtomicBool::new(false);
    let mut rng = GaussianRng::new(0x6e6f_6973_6500 ^ b as u64);
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal()).collect() };
    let (noise_lat, noise_st) = match reference.is_some() {
        true => (
            draw(b * slots * c.latent_per_frame()),
            draw(b * slots * c.n_states),
        ),
        false => (Vec::new(), Vec::new()),
    };
    let inputs_file = match reference.as_deref() {
        Some(r) => {
            let f = r.job.path().join(format!("inputs-b{b}.safetensors"));
            write_plan_inputs(&f, c, inputs, &noise_lat, &noise_st, b, HORIZON)?;
            Some(f)
        }
        None => None,
    };
    let mut out = BatchTiming {
        ms: Vec::new(),
        cpu_ms: Vec::new(),
        reference: None,
        other: None,
    };
    let (mut ref_ms, mut ref_cpu) = (Vec::new(), Vec::new());
    let mut window = None;
    for run in 0..=runs {
        if run == 1 {
            // After the warm-ups: from here on everything the machine does is either one of the
            // two arms or load that disturbs the comparison.
            window = Some(LoadWindow::start(reference.as_deref().map(|r| r.arm.pid)));
        }
        let noise = match (run, &inputs_file) {
            (0, Some(_)) => NoiseSource::Explicit {
                latents: &noise_lat,
                states: &noise_st,
            },
            _ => NoiseSource::Seeded(run as u64),
        };
        let (t, c0) = (Instant::now(), own_cpu_ms());
        let scores = match group {
            None => imagine_and_score(model, ws, inputs, &noise, s, &cancel),
            Some(g) => imagine_in_groups(model, ws, inputs, &noise, s, g, &cancel, &mut |_| {
                GroupControl::Continue
            }),
        }
        .map_err(|e| e.to_string())?;
        if run > 0 {
            out.ms.push(t.elapsed().as_secs_f64() * 1e3);
            out.cpu_ms.push(own_cpu_ms() - c0);
        }
        let (Some(r), Some(f)) = (reference.as_deref_mut(), &inputs_file) else {
            continue;
        };
        let theirs = r.arm.decide(f, HORIZON, STEPS, s.stagger_width)?;
        r.arm.wait_idle();
        if run == 0 {
            let agreed = agreement(&ws.advantages()[..b], scores.best, &theirs)?;
            out.reference = Some(ReferenceTiming {
                ms: Vec::new(),
                cpu_ms: Vec::new(),
                max_abs_advantage_diff: agreed.max_abs_advantage_diff,
                same_best: agreed.same_best,
            });
        } else {
            ref_ms.push(theirs.ms);
            ref_cpu.push(theirs.cpu_ms);
        }
    }
    out.other = window.and_then(|w| w.finish());
    if let Some(r) = out.reference.as_mut() {
        (r.ms, r.cpu_ms) = (ref_ms, ref_cpu);
    }
    Ok(out)
}

/// `--kernels`: every trunk linear layer of each config on both kernels against one core's FMA
/// peak, all measured now.
fn probe_kernels(names: &[&str], args: &Args) -> std::process::ExitCode {
    let lvl = format!("{:?}", weaver_model::simd::level());
    if !args.json {
        println!(
            "{:10} {:14} {:>5} {:>5} {:>7} {:>9} {:>9} {:>6} {:>9} {:>6}",
            "config",
            "layer",
            "rows",
            "depth",
            "outputs",
            "fma_peak",
            "panel",
            "of_pk",
            "faer",
            "of_pk"
        );
    }
    for &name in names {
        let loaded = match load(name, args) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("error: {e}");
                return std::process::ExitCode::from(2);
            }
        };
        let Some(probe) = probe_layers(&loaded.model.cfg, KERNEL_ROUNDS) else {
            eprintln!(
                "weaver-bench: --kernels needs AVX2 + FMA or AVX-512 (the panel kernel's paths)"
            );
            return std::process::ExitCode::from(2);
        };
        let peak = probe.fma_peak_gflops;
        for r in probe.layers {
            let l = r.shape;
            if args.json {
                let round = |x: f64| (x * 1e3).round() / 1e3;
                let line = serde_json::json!({
                    "config": name,
                    "layer": l.name,
                    "rows": l.rows,
                    "depth": l.depth,
                    "outputs": l.outputs,
                    "weight": [l.layer.0, l.layer.1],
                    "level": lvl,
                    "fma_peak_gflops": round(peak),
                    "panel_gflops": round(r.panel_gflops),
                    "panel_of_peak": round(r.panel_gflops / peak),
                    "faer_gflops": round(r.faer_gflops),
                    "faer_of_peak": round(r.faer_gflops / peak),
                });
                println!("{line}");
            } else {
                println!(
                    "{name:10} {:14} {:>5} {:>5} {:>7} {peak:>9.2} {:>9.2} {:>6.2} {:>9.2} {:>6.2}",
                    l.name,
                    l.rows,
                    l.depth,
                    l.outputs,
                    r.panel_gflops,
                    r.panel_gflops / peak,
                    r.faer_gflops,
                    r.faer_gflops / peak
                );
            }
        }
    }
    std::process::ExitCode::SUCCESS
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    if args.backend == tools::Backend::Cuda {
        return run_cuda(&args);
    }
    if args.config == "full" {
        eprintln!("weaver-bench: --config full is the released shape (tens of TFLOP per decision): use --backend cuda");
        return std::process::ExitCode::from(2);
    }
    let threads = weaver_model::workspace::resolve_threads(args.threads.unwrap_or(0));
    let names: Vec<&str> = if args.config == "all" {
        vec!["tiny", "cpu-small"]
    } else {
        vec![args.config.as_str()]
    };
    if args.kernels {
        return probe_kernels(&names, &args);
    }
    if !args.json {
        println!(
            "{:10} {:>3} {:>7} {:>5} {:>10} {:>9} {:>9} {:>9} {:>9} {:>10} {:>6} {:>9} {:>6} {:>9} {:>9} {:>7}",
            "config",
            "B",
            "threads",
            "group",
            "ms_median",
            "ms_min",
            "cpu_ms",
            "gflop",
            "gflops",
            "roofline",
            "ratio",
            "fma_peak",
            "of_pk",
            "vs_B4",
            "ref_ms",
            "speedup"
        );
    }
    for name in names {
        let loaded = match load(name, &args) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("error: {e}");
                return std::process::ExitCode::from(2);
            }
        };
        let mut reference = match args.reference_cmd.as_deref() {
            None => None,
            Some(cmd) => match start_reference(
                cmd,
                name,
                &loaded,
                threads,
                std::time::Duration::from_secs(args.reference_timeout_s),
            ) {
                Ok(r) => Some(r),
                Err(e) => {
                    eprintln!("error: {e}");
                    return std::process::ExitCode::from(2);
                }
            },
        };
        let model = &loaded.model;
        let c = &model.cfg;
        let b_max = args.batch.iter().copied().max().unwrap_or(1);
        let mut ws = Workspace::new(model, b_max, HORIZON);
        let kpf = c.latent_per_frame();
        let wave =
            |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| ((i as f32) * f).sin()).collect() };
        let mem_lat = wave(c.n_memory * kpf, 0.37);
        let mem_st = wave(c.n_memory * c.n_states, 0.11);
        let hist_lat = wave(c.n_history * kpf, 0.23);
        let hist_st = wave(c.n_history * c.n_states, 0.19);
        let hist_act = wave(c.n_history * c.n_actions, 0.07);
        let task = wave(model.task_dim(), 0.5);
        let cand = wave(b_max * HORIZON * c.n_actions, 0.29);
        let mut ms_b4 = None;
        for &b in &args.batch {
            let inputs = PlanInputs {
                memory_latents: &mem_lat,
                memory_states: &mem_st,
                history_latents: &hist_lat,
                history_states: &hist_st,
                history_actions: &hist_act,
                task: &task,
                candidate_actions: &cand[..b * HORIZON * c.n_actions],
                last_history_actions: None,
            };
            let s = PlanSettings {
                denoise_steps: STEPS,
                stagger_width: 0,
                threads,
                ..PlanSettings::from_config(c, b, HORIZON)
            };
            let group = (args.group > 0 && args.group < b).then_some(args.group);
            let timed = match time_batch(
                model,
                &mut ws,
                &inputs,
                &s,
                group,
                args.runs.max(1),
                reference.as_mut(),
            ) {
                Ok(t) => t,
                Err(e) => {
                    eprintln!("error: {e}");
                    return std::process::ExitCode::from(2);
                }
            };
            let (mut times, mut cpu) = (timed.ms, timed.cpu_ms);
            let mut reference_row = timed.reference;
            let ref_ms_min = reference_row
                .as_ref()
                .map(|r| r.ms.iter().copied().fold(f64::INFINITY, f64::min));
            let ref_ms = reference_row.as_mut().map(|r| median(&mut r.ms));
            let ref_cpu_ms = reference_row.as_mut().map(|r| median(&mut r.cpu_ms));
            let other_cores = timed.other.map(|o| o.other_cores());
            let cpu_ms = median(&mut cpu);
            let ms_min = times.iter().copied().fold(f64::INFINITY, f64::min);
            let ms = median(&mut times);
            if b == 4 {
                ms_b4 = Some(ms);
            }
            let gflop = decision_flops(c, b, HORIZON, STEPS, 0) / 1e9;
            let gflops = gflop / (ms / 1e3);
            let par = if threads <= 1 {
                Par::Seq
            } else {
                Par::rayon(threads)
            };
            let (m, k, n) = dominant_gemm(c, b, HORIZON);
            let (roof, peak, roof_load) = match args.no_roofline {
                true => (None, None, None),
                false => {
                    let window = LoadWindow::start(None);
                    let r = roofline(m, k, n, par);
                    let p = fma_peak_gflops(threads, 0.5);
                    (Some(r), p, window.finish())
                }
            };
            let roofline_other_cores = roof_load.map(|o| o.other_cores());
            // Quiet when both the timed runs and the roofline ran undisturbed.
            let quiet = other_cores.map(|o| {
                o < QUIET_OTHER_CORES && roofline_other_cores.is_none_or(|r| r < QUIET_OTHER_CORES)
            });
            let vs_b4 = ms_b4.map_or(f64::NAN, |r| ms / r);
            if args.json {
                // A skipped roofline is null: NaN is not JSON.
                let round =
                    |x: f64, digits: i32| (x * 10f64.powi(digits)).round() / 10f64.powi(digits);
                let line = serde_json::json!({
                    "config": name,
                    "batch": b,
                    "threads": threads,
                    "group": group.unwrap_or(b),
                    "ms_median": round(ms, 3),
                    "gflop": round(gflop, 4),
                    "gflops": round(gflops, 2),
                    "roofline_gflops": roof.map(|r| round(r, 2)),
                    "ratio": roof.map(|r| round(gflops / r, 3)),
                    "fma_peak_gflops": peak.map(|p| round(p, 2)),
                    "peak_ratio": peak.map(|p| round(gflops / p, 3)),
                    "ms_min": round(ms_min, 3),
                    "cpu_ms": round(cpu_ms, 3),
                    "dominant_gemm": [m, k, n],
                    "runs": times.len(),
                    "other_cores": other_cores.map(|o| round(o, 3)),
                    "roofline_other_cores": roofline_other_cores.map(|o| round(o, 3)),
                    "quiet": quiet,
                    "reference_ms": ref_ms.map(|r| round(r, 3)),
                    "reference_ms_min": ref_ms_min.map(|r| round(r, 3)),
                    "reference_cpu_ms": ref_cpu_ms.map(|r| round(r, 3)),
                    "speedup": ref_ms.map(|r| round(r / ms, 3)),
                    "reference_max_abs_advantage_diff":
                        reference_row.as_ref().map(|r| r.max_abs_advantage_diff),
                    "reference_same_best": reference_row.as_ref().map(|r| r.same_best),
                    "reference_torch": reference.as_ref().map(|r| r.arm.torch.clone()),
                });
                println!("{line}");
            } else {
                let roof = roof.unwrap_or(f64::NAN);
                let peak = peak.unwrap_or(f64::NAN);
                let ref_ms = ref_ms.unwrap_or(f64::NAN);
                println!(
                    "{name:10} {b:>3} {threads:>7} {:>5} {ms:>10.2} {ms_min:>9.2} {cpu_ms:>9.2} {gflop:>9.3} {gflops:>9.2} {roof:>10.2} {:>6.2} {peak:>9.2} {:>6.2} {vs_b4:>9.2} {ref_ms:>9.2} {:>7.2}",
                    group.unwrap_or(b),
                    gflops / roof,
                    gflops / peak,
                    ref_ms / ms
                );
                if quiet == Some(false) {
                    println!(
                        "{:10} not quiet: other processes used {:.2} of our CPUs during the timed runs, {:.2} during the roofline",
                        "",
                        other_cores.unwrap_or(f64::NAN),
                        roofline_other_cores.unwrap_or(0.0)
                    );
                }
                if let Some(r) = &reference_row {
                    println!(
                        "{:10} reference decision (same noise): max |Δ advantage| {:.2e}, same best: {}",
                        "", r.max_abs_advantage_diff, r.same_best
                    );
                }
            }
        }
    }
    std::process::ExitCode::SUCCESS
}
