//! weaver-bench's reference arm: the PyTorch port of the reference planner
//! (`tools/reference/weaver_ref.py serve`) as a child process, timed alternately with our decision
//! in the same run, on the same weights, inputs and noise, so that "ours vs the reference" is a
//! ratio of one run and the two decisions can be compared.
//!
//! Protocol (one JSON document per line): the child prints `{"ready": true, "torch": …, "pid": …}`
//! once the model is loaded; each request `{"inputs": FILE, "horizon": h, "steps": S, "stagger": w}`
//! is answered with `{"ms": wall ms, "cpu_ms": process CPU ms, "advantages": [...], "best": k}`. Inputs travel as a
//! safetensors file in the fixtures' `inputs.safetensors` layout, written once per batch size.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use weaver_model::weights::NamedTensor;
use weaver_model::{ModelConfig, PlanInputs};

/// One decision of the reference.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceDecision {
    /// Wall time of the decision inside the reference process [ms] (inputs already in memory,
    /// as ours).
    pub ms: f64,
    /// CPU time of the reference process during the decision [ms] (all its threads, spinning
    /// included).
    pub cpu_ms: f64,
    /// Advantage per candidate.
    pub advantages: Vec<f32>,
    /// Argmax of the advantages.
    pub best: usize,
}

/// How one decision of ours agrees with the reference's on the same inputs and noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// Largest |ours − reference| over the candidates' advantages.
    pub max_abs_advantage_diff: f64,
    /// Whether both picked the same candidate.
    pub same_best: bool,
}

/// Compares our advantages and pick with the reference's decision. A different candidate count
/// or a non-finite advantage on either side is a broken decision, not a small difference: a NaN
/// would vanish in the maximum (`f64::max` ignores it) and the line would read as agreement.
pub fn agreement(
    ours: &[f32],
    our_best: usize,
    theirs: &ReferenceDecision,
) -> Result<Agreement, String> {
    if theirs.advantages.len() != ours.len() {
        return Err(format!(
            "reference scored {} candidates, not {}",
            theirs.advantages.len(),
            ours.len()
        ));
    }
    if let Some(bad) = ours
        .iter()
        .chain(&theirs.advantages)
        .find(|a| !a.is_finite())
    {
        return Err(format!(
            "non-finite advantage {bad}: ours {ours:?}, reference {:?}",
            theirs.advantages
        ));
    }
    let max_abs_advantage_diff = ours
        .iter()
        .zip(&theirs.advantages)
        .map(|(a, t)| f64::from((a - t).abs()))
        .fold(0.0, f64::max);
    Ok(Agreement {
        max_abs_advantage_diff,
        same_best: theirs.best == our_best,
    })
}

/// A running reference process.
pub struct ReferenceArm {
    child: Child,
    stdin: Option<ChildStdin>,
    /// Its stdout, one line per message, read by a thread so that a reference that stops
    /// answering costs at most `timeout`, not the bench.
    lines: Receiver<std::io::Result<String>>,
    timeout: Duration,
    /// The torch version the reference reported.
    pub torch: String,
    /// The reference process (the one running the model, whatever `sh` started it).
    pub pid: u32,
}

impl ReferenceArm {
    /// Start `command` (run by `sh -c`, so it may carry its interpreter and script) with
    /// `--config <yaml> --weights <file> --threads <n>` appended, and wait until it has loaded
    /// the model. Every answer, the ready line included, must come within `timeout`, or the
    /// reference is killed and the call fails.
    pub fn start(
        command: &str,
        config_yaml: &Path,
        weights: &Path,
        threads: usize,
        timeout: Duration,
    ) -> Result<Self, String> {
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(format!("{command} \"$@\""))
            .arg("weaver-reference")
            .arg("--config")
            .arg(config_yaml)
            .arg("--weights")
            .arg(weights)
            .arg("--threads")
            .arg(threads.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            // Its own process group: `sh` and whatever it starts are killed together.
            .process_group(0)
            .spawn()
            .map_err(|e| format!("reference command {command:?}: {e}"))?;
        let stdin = child.stdin.take();
        let stdout = BufReader::new(child.stdout.take().ok_or("reference: no stdout")?);
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in stdout.lines() {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut arm = Self {
            child,
            stdin,
            lines,
            timeout,
            torch: String::new(),
            pid: 0,
        };
        let ready = arm.read_line()?;
        if ready["ready"] != true {
            return Err(format!("reference: expected the ready line, got {ready}"));
        }
        arm.torch = ready["torch"].as_str().unwrap_or("?").to_string();
        arm.pid = ready["pid"]
            .as_u64()
            .and_then(|p| u32::try_from(p).ok())
            .ok_or_else(|| format!("reference: no pid in the ready line {ready}"))?;
        Ok(arm)
    }

    fn read_line(&mut self) -> Result<serde_json::Value, String> {
        let line = match self.lines.recv_timeout(self.timeout) {
            Ok(Ok(line)) => line,
            Ok(Err(e)) => return Err(format!("reference: reading its answer: {e}")),
            Err(RecvTimeoutError::Disconnected) => {
                let status = self.child.wait().map_err(|e| e.to_string())?;
                return Err(format!(
                    "reference exited ({status}) before answering; its stderr is above"
                ));
            }
            Err(RecvTimeoutError::Timeout) => {
                self.kill();
                return Err(format!(
                    "reference did not answer within {} s; killed",
                    self.timeout.as_secs_f64()
                ));
            }
        };
        serde_json::from_str(line.trim()).map_err(|e| format!("reference answered {line:?}: {e}"))
    }

    /// SIGKILL to the reference's whole process group, then reap `sh`.
    fn kill(&mut self) {
        // SAFETY: kill(2) on our child's process group (its pgid is its pid, `process_group(0)`).
        unsafe { libc::kill(-(self.child.id() as libc::pid_t), libc::SIGKILL) };
        let _ = self.child.wait();
    }

    /// One decision on the inputs in `inputs` (written by [`write_plan_inputs`]).
    pub fn decide(
        &mut self,
        inputs: &Path,
        horizon: usize,
        steps: usize,
        stagger: usize,
    ) -> Result<ReferenceDecision, String> {
        let request = serde_json::json!({
            "inputs": inputs,
            "horizon": horizon,
            "steps": steps,
            "stagger": stagger,
        });
        let stdin = self.stdin.as_mut().ok_or("reference: stdin closed")?;
        writeln!(stdin, "{request}")
            .and_then(|()| stdin.flush())
            .map_err(|e| format!("reference: sending a request: {e}"))?;
        let answer = self.read_line()?;
        let bad = || format!("reference: malformed answer {answer}");
        let ms = answer["ms"].as_f64().ok_or_else(bad)?;
        let cpu_ms = answer["cpu_ms"].as_f64().ok_or_else(bad)?;
        let advantages = answer["advantages"]
            .as_array()
            .ok_or_else(bad)?
            .iter()
            .map(|a| a.as_f64().map(|a| a as f32).ok_or_else(bad))
            .collect::<Result<Vec<f32>, String>>()?;
        let best = answer["best"].as_u64().ok_or_else(bad)? as usize;
        Ok(ReferenceDecision {
            ms,
            cpu_ms,
            advantages,
            best,
        })
    }
}

impl ReferenceArm {
    /// Wait (≤ 200 ms) until the reference's threads stop using CPU: libgomp's workers spin for
    /// several ms after each parallel region by default, and would take a core from our next
    /// timed decision.
    pub fn wait_idle(&self) {
        crate::cpuload::wait_idle(self.pid, std::time::Duration::from_millis(200));
    }
}

impl Drop for ReferenceArm {
    fn drop(&mut self) {
        // End of input ends the serve loop; give it a few seconds, then kill, so that no process
        // outlives the bench and a stuck one cannot hold it.
        drop(self.stdin.take());
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            if !matches!(self.child.try_wait(), Ok(None)) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill();
    }
}

/// A scratch folder for the files the reference reads, removed on drop.
pub struct JobDir(PathBuf);

impl JobDir {
    /// A fresh folder under the temp dir.
    pub fn new(tag: &str) -> Result<Self, String> {
        let path = std::env::temp_dir().join(format!("weaver-bench-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Self(path))
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for JobDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Write f32 tensors (name, shape, values) as a safetensors file.
pub fn write_tensors<'a>(
    path: &Path,
    tensors: impl IntoIterator<Item = (String, Vec<usize>, &'a [f32])>,
) -> Result<(), String> {
    let owned: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views = owned
        .iter()
        .map(|(n, s, d)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                .map(|v| (n.clone(), v))
                .map_err(|e| format!("{n}: {e}"))
        })
        .collect::<Result<Vec<_>, String>>()?;
    let bytes = safetensors::tensor::serialize(views, None).map_err(|e| e.to_string())?;
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// The model's weights as the reference loads them.
pub fn write_weights(path: &Path, tensors: &[NamedTensor]) -> Result<(), String> {
    write_tensors(
        path,
        tensors
            .iter()
            .map(|(n, s, v)| (n.clone(), s.clone(), v.as_slice())),
    )
}

/// Split `[frames][K][P][F]` latents into one `(1 or B, frames, P, F)` tensor per view.
fn per_view(
    cfg: &ModelConfig,
    prefix: &str,
    latents: &[f32],
    lead: usize,
    frames: usize,
) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let pf = cfg.patches * cfg.features;
    let k = cfg.views.len();
    cfg.views
        .iter()
        .enumerate()
        .map(|(v, name)| {
            let values = (0..lead * frames)
                .flat_map(|fr| &latents[(fr * k + v) * pf..(fr * k + v + 1) * pf])
                .copied()
                .collect();
            (
                format!("{prefix}.{name}"),
                vec![lead, frames, cfg.patches, cfg.features],
                values,
            )
        })
        .collect()
}

/// One decision's inputs and noise in the fixtures' `inputs.safetensors` layout. `noise_latents`
/// / `noise_states` are [`weaver_model::NoiseSource::Explicit`]'s layout (`[B][n_h + h]…`).
pub fn write_plan_inputs(
    path: &Path,
    cfg: &ModelConfig,
    inp: &PlanInputs<'_>,
    noise_latents: &[f32],
    noise_states: &[f32],
    batch: usize,
    horizon: usize,
) -> Result<(), String> {
    let (nm, nh, ns, na) = (cfg.n_memory, cfg.n_history, cfg.n_states, cfg.n_actions);
    let slots = nh + horizon;
    let mut t = Vec::new();
    t.extend(per_view(cfg, "memory", inp.memory_latents, 1, nm));
    t.extend(per_view(cfg, "context", inp.history_latents, 1, nh));
    t.extend(per_view(cfg, "noise", noise_latents, batch, slots));
    let own = |n: &str, s: Vec<usize>, v: &[f32]| (n.to_string(), s, v.to_vec());
    t.push(own("memory.states", vec![1, nm, ns], inp.memory_states));
    t.push(own("context.states", vec![1, nh, ns], inp.history_states));
    t.push(own("noise.states", vec![batch, slots, ns], noise_states));
    t.push(own("history_actions", vec![1, nh, na], inp.history_actions));
    t.push(own(
        "candidate_actions",
        vec![batch, horizon, na],
        inp.candidate_actions,
    ));
    t.push(own("task", vec![1, inp.task.len()], inp.task));
    write_tensors(
        path,
        t.iter()
            .map(|(n, s, v)| (n.clone(), s.clone(), v.as_slice())),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn theirs(advantages: Vec<f32>, best: usize) -> ReferenceDecision {
        ReferenceDecision {
            ms: 1.0,
            cpu_ms: 1.0,
            advantages,
            best,
        }
    }

    #[test]
    fn agreement_is_the_largest_advantage_difference_and_the_pick() {
        let got = agreement(&[0.5, -1.0, 2.0], 2, &theirs(vec![0.25, -1.0, 2.5], 2)).unwrap();
        assert_eq!(got.max_abs_advantage_diff, 0.5);
        assert!(got.same_best);
        let got = agreement(&[0.5, 3.0], 1, &theirs(vec![0.5, 3.0], 0)).unwrap();
        assert_eq!(got.max_abs_advantage_diff, 0.0);
        assert!(!got.same_best);
    }

    // f64::max drops a NaN, so without the check a broken decision of ours would print a
    // difference of 0 next to an agreeing reference.
    #[test]
    fn a_non_finite_advantage_on_either_side_is_an_error() {
        for (ours, reference) in [
            (vec![0.5, f32::NAN], vec![0.5, 0.7]),
            (vec![0.5, 0.7], vec![f32::INFINITY, 0.7]),
            (vec![f32::NEG_INFINITY, 0.7], vec![0.5, 0.7]),
        ] {
            let err = agreement(&ours, 0, &theirs(reference, 0)).unwrap_err();
            assert!(err.contains("non-finite advantage"), "{err}");
        }
    }

    #[test]
    fn a_different_candidate_count_is_an_error() {
        let err = agreement(&[0.5, 0.7], 0, &theirs(vec![0.5], 0)).unwrap_err();
        assert!(err.contains("scored 1 candidates, not 2"), "{err}");
    }
}
