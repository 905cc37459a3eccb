//! Decision replay: re-runs the world model and the selection rule on a logged decision's inputs
//! (frames, task, actions, seed, settings) — the planner side of `weaver-audit replay`.
//!
//! The actions fed to the model are in the record (`wm_actions`), and so is what they were made
//! from (the batch's `chunks`): with the action adapter ([`ModelReplayer::with_adapter`]) the
//! replay derives them again the way the planner did ([`adapt`] from the newest history frame's
//! raw state, [`ActionAlignment::fed_action`]) and compares them bit for bit, so a record whose
//! chunks are not the ones its decision scored does not replay as agreeing.

use core::sync::atomic::AtomicBool;
use std::path::{Path, PathBuf};

use shm_types::limits::{MAX_CANDIDATES, STATE_DIM};
use shm_types::CandidateBatch;

use weaver_log::attachment_names;
use weaver_log::read::LogFile;
use weaver_log::record::DecisionRecord;
use weaver_log::replay::{ActionsCheck, DecisionReplayer, ReplayInputs, ReplayOutcome};
use weaver_model::{GroupControl, ModelConfig, PlanInputs, PlanSettings, WeaverModel, Workspace};
use weaver_motion::adapter::{ActionAdapter, AdapterBounds, AdapterMlp, AdapterOutput, NormStats};

use crate::alignment::{imagine_aligned, ActionAlignment, AlignedScores, AlignedScratch};
use crate::choice::choose;
use crate::executor::adapt;
use crate::layout::{normalise_state, state_normalisation, ADAPTER_FRAMES, MAX_SCORED_FRAMES};
use crate::schedule::schedule_kind;

/// Replays decisions with one model.
pub struct ModelReplayer {
    model: WeaverModel,
    workspace: Workspace,
    aligned: AlignedScratch,
    rewards: Vec<f32>,
    values: Vec<f32>,
    state_mean: [f32; STATE_DIM],
    state_std: [f32; STATE_DIM],
    advantage_threshold: Option<f32>,
    memory_latents: Vec<f32>,
    memory_states: Vec<f32>,
    history_latents: Vec<f32>,
    history_states: Vec<f32>,
    history_actions: Vec<f32>,
    candidate_actions: Vec<f32>,
    /// The planner's action adapter, with the batch it converts and its output.
    adapter: Option<(ActionAdapter, Box<CandidateBatch>, AdapterOutput)>,
}

/// The action adapter the daemon builds (`ActionAdapter::from_files`: the reference bounds), from
/// its weights file and the norm stats text the log carries.
pub fn load_adapter(weights: &Path, norm_stats_json: &str) -> Result<ActionAdapter, String> {
    let mlp = AdapterMlp::load(weights).map_err(|e| e.to_string())?;
    let norm = NormStats::from_json_str(norm_stats_json)?;
    ActionAdapter::new(mlp, AdapterBounds::default(), norm).map_err(|e| e.to_string())
}

/// The pieces a replay needs from a log: the resolved model config and the norm stats the daemon
/// ran with (both attached to every file), and its advantage threshold (context metadata).
pub struct LoggedSetup {
    pub model_yaml: String,
    pub norm_stats_json: String,
    pub advantage_threshold: Option<f32>,
    /// The compute backend that made the decisions (`cpu`, `cuda`; context metadata `backend`,
    /// absent in logs written before it was recorded, which were all CPU).
    pub backend: Option<String>,
    /// The action adapter's weights file the daemon ran with, where the log says (context
    /// metadata `adapter_weights`, else the effective configuration's `[adapter] weights`); a
    /// path on the machine that wrote the log.
    pub adapter_weights: Option<PathBuf>,
}

/// `[adapter] weights` of the effective configuration attachment (the daemon's `Debug` form of
/// its configuration: `adapter: AdapterSection { weights: "…", … }`); `None` where it is absent
/// or the path needs escapes to read back.
fn adapter_weights_in(effective_config: &str) -> Option<PathBuf> {
    let section = &effective_config[effective_config.find("adapter: AdapterSection {")?..];
    let line = section
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with("weights: "))?;
    let path = line.strip_prefix("weights: \"")?.strip_suffix("\",")?;
    (!path.contains(['\\', '"'])).then(|| PathBuf::from(path))
}

impl LoggedSetup {
    /// Reads the setup from the first file that carries it.
    pub fn from_logs(files: &[LogFile]) -> Result<Self, String> {
        let text = |name: &str| {
            files
                .iter()
                .find_map(|f| f.attachment(name))
                .map(|b| String::from_utf8_lossy(b).into_owned())
                .ok_or_else(|| format!("no attachment {name} in the log"))
        };
        let threshold = files
            .iter()
            .flat_map(|f| f.metadata.iter())
            .find_map(|(_, m)| m.get("advantage_threshold").cloned());
        let advantage_threshold = match threshold.as_deref() {
            None | Some("none") => None,
            Some(t) => Some(
                t.parse::<f32>()
                    .map_err(|e| format!("advantage_threshold {t:?}: {e}"))?,
            ),
        };
        let backend = files
            .iter()
            .flat_map(|f| f.metadata.iter())
            .find_map(|(_, m)| m.get("backend").cloned());
        let adapter_weights = files
            .iter()
            .flat_map(|f| f.metadata.iter())
            .find_map(|(_, m)| m.get("adapter_weights").map(PathBuf::from))
            .or_else(|| {
                let text = text(attachment_names::EFFECTIVE_CONFIG).ok()?;
                adapter_weights_in(&text)
            });
        Ok(Self {
            model_yaml: text(attachment_names::MODEL_CONFIG)?,
            norm_stats_json: text(attachment_names::NORM_STATS)?,
            advantage_threshold,
            backend,
            adapter_weights,
        })
    }
}

impl ModelReplayer {
    /// A replayer over `weights` with the logged setup.
    pub fn new(setup: &LoggedSetup, weights: &Path) -> Result<Self, String> {
        // The CPU port replays CPU decisions bit for bit; another backend's agree only within
        // its tolerance, so comparing them bit for bit would report every one as a mismatch.
        if let Some(backend) = setup.backend.as_deref().filter(|b| *b != "cpu") {
            return Err(format!(
                "the decisions were made by the {backend} backend, which the CPU port does not \
                 reproduce bit for bit: only CPU logs replay"
            ));
        }
        let cfg =
            ModelConfig::from_logged_yaml_str(&setup.model_yaml).map_err(|e| e.to_string())?;
        let model = WeaverModel::load(cfg, weights).map_err(|e| e.to_string())?;
        let norm =
            weaver_motion::adapter::norm_stats::NormStats::from_json_str(&setup.norm_stats_json)?;
        let (state_mean, state_std) = state_normalisation(&norm);
        let c = &model.cfg;
        let frame = c.views.len() * c.patches * c.features;
        let h_max = ADAPTER_FRAMES;
        // Records of either convention replay here, the training slots' tails included.
        let workspace = Workspace::new(&model, MAX_CANDIDATES, h_max).with_candidate_tails(&model);
        Ok(Self {
            aligned: AlignedScratch::new(&model, MAX_CANDIDATES, h_max),
            rewards: vec![0.0; MAX_CANDIDATES * MAX_SCORED_FRAMES],
            values: vec![0.0; MAX_CANDIDATES * MAX_SCORED_FRAMES],
            memory_latents: vec![0.0; c.n_memory * frame],
            memory_states: vec![0.0; c.n_memory * STATE_DIM],
            history_latents: vec![0.0; c.n_history * frame],
            history_states: vec![0.0; c.n_history * STATE_DIM],
            history_actions: vec![0.0; c.n_history * STATE_DIM],
            candidate_actions: vec![0.0; MAX_CANDIDATES * h_max * STATE_DIM],
            adapter: None,
            model,
            workspace,
            state_mean,
            state_std,
            advantage_threshold: setup.advantage_threshold,
        })
    }

    /// Also derives each decision's fed actions from its chunks with `adapter` (the daemon's:
    /// [`load_adapter`]) and compares them ([`DecisionReplayer::check_actions`]).
    pub fn with_adapter(mut self, adapter: ActionAdapter) -> Self {
        let batch = shm_types::wire::boxed_zeroed::<CandidateBatch>();
        self.adapter = Some((adapter, batch, AdapterOutput::default()));
        self
    }

    fn normalise(&self, raw: &[f32; STATE_DIM], out: &mut [f32]) {
        normalise_state(raw, &self.state_mean, &self.state_std, out);
    }
}

/// Compares every action `r` says was fed with the one the adapter output `adapted` and the
/// record's history actions give in that slot.
fn compare_fed(r: &DecisionRecord, adapted: &AdapterOutput) -> Result<ActionsCheck, String> {
    let alignment = ActionAlignment::from_code(r.action_alignment)
        .ok_or_else(|| format!("unknown action_alignment code {}", r.action_alignment))?;
    let (nh, h) = (r.n_history as usize, r.horizon_frames as usize);
    if h > alignment.max_horizon() || nh > crate::layout::MAX_HISTORY_FRAMES {
        return Err(format!("{nh} history frames, horizon {h}"));
    }
    let mut first = None;
    let mut count = 0;
    for c in 0..r.evaluated_candidates as usize {
        let mut wm = [[0.0f32; STATE_DIM]; ADAPTER_FRAMES];
        let actions = adapted.candidate_actions_norm(c);
        for (f, frame) in wm.iter_mut().enumerate() {
            frame.copy_from_slice(&actions[f * STATE_DIM..(f + 1) * STATE_DIM]);
        }
        for f in 0..nh + h {
            let derived = alignment.fed_action(&r.history_actions, &wm, nh, f);
            let i = DecisionRecord::wm_action_index(c, f, 0);
            let logged = &r.wm_actions[i..i + STATE_DIM];
            for (k, (a, b)) in logged.iter().zip(derived).enumerate() {
                if a.to_bits() != b.to_bits() {
                    count += 1;
                    first.get_or_insert((c, f, k, *a, *b));
                }
            }
        }
    }
    Ok(match first {
        None => ActionsCheck::Agree,
        Some((candidate, frame, dim, logged, derived)) => ActionsCheck::Differ {
            candidate,
            frame,
            dim,
            logged,
            derived,
            count,
        },
    })
}

impl DecisionReplayer for ModelReplayer {
    fn model_id(&self) -> [u8; 32] {
        self.model.model_id()
    }

    fn check_actions(&mut self, inputs: &ReplayInputs<'_>) -> Result<ActionsCheck, String> {
        let Some((adapter, batch, adapted)) = self.adapter.as_mut() else {
            return Ok(ActionsCheck::NotChecked);
        };
        let r = inputs.record;
        // The planner's start state: the newest history frame's raw state (its staging).
        let start = &inputs
            .history_frames
            .last()
            .ok_or("the record has no history frame")?
            .state;
        // Every candidate of the batch, as the planner converts them (a row does not depend on
        // the others, but the batch is what it was).
        batch.n_candidates = r.n_candidates;
        batch.n_steps = r.n_steps;
        batch.chunks = r.chunks;
        adapt(adapter, batch, start, adapted)?;
        compare_fed(r, adapted)
    }

    fn replay(&mut self, inputs: &ReplayInputs<'_>) -> Result<ReplayOutcome, String> {
        let r: &DecisionRecord = inputs.record;
        let c = self.model.cfg.clone();
        let frame = c.views.len() * c.patches * c.features;
        let (m, nh) = (inputs.memory_frames.len(), inputs.history_frames.len());
        if m != c.n_memory || nh != c.n_history {
            return Err(format!(
                "record has {m} memory / {nh} history frames, model wants {} / {}",
                c.n_memory, c.n_history
            ));
        }
        for (j, f) in inputs.memory_frames.iter().enumerate() {
            self.memory_latents[j * frame..(j + 1) * frame].copy_from_slice(&f.latents[..frame]);
            let mut s = [0.0f32; STATE_DIM];
            self.normalise(&f.state, &mut s);
            self.memory_states[j * STATE_DIM..(j + 1) * STATE_DIM].copy_from_slice(&s);
        }
        for (j, f) in inputs.history_frames.iter().enumerate() {
            self.history_latents[j * frame..(j + 1) * frame].copy_from_slice(&f.latents[..frame]);
            let mut s = [0.0f32; STATE_DIM];
            self.normalise(&f.state, &mut s);
            self.history_states[j * STATE_DIM..(j + 1) * STATE_DIM].copy_from_slice(&s);
        }
        self.history_actions
            .copy_from_slice(&r.history_actions[..nh * STATE_DIM]);
        let (b, h) = (r.evaluated_candidates as usize, r.horizon_frames as usize);
        if b == 0 || b > MAX_CANDIDATES || h == 0 || h > ADAPTER_FRAMES {
            return Err(format!(
                "record counts out of range: {b} candidates, horizon {h}"
            ));
        }
        for cand in 0..b {
            for f in 0..h {
                let src = DecisionRecord::wm_action_index(cand, nh + f, 0);
                let dst = (cand * h + f) * STATE_DIM;
                self.candidate_actions[dst..dst + STATE_DIM]
                    .copy_from_slice(&r.wm_actions[src..src + STATE_DIM]);
            }
        }
        let task = inputs.task.embedding();
        let plan_inputs = PlanInputs {
            memory_latents: &self.memory_latents,
            memory_states: &self.memory_states,
            history_latents: &self.history_latents,
            history_states: &self.history_states,
            history_actions: &self.history_actions,
            task,
            candidate_actions: &self.candidate_actions[..b * h * STATE_DIM],
            last_history_actions: None,
        };
        let settings = PlanSettings {
            batch: b,
            horizon_frames: h,
            denoise_steps: r.denoise_steps as usize,
            stagger_width: r.stagger_width as usize,
            schedule: schedule_kind(r.schedule, &c)?,
            use_kv_cache: true,
            // Decisions are bit-identical at any thread count (tiles fixed by the shapes), so a
            // log written with any `worker_threads` replays exactly on one thread.
            threads: 1,
        };
        let alignment = ActionAlignment::from_code(r.action_alignment)
            .ok_or_else(|| format!("unknown action_alignment code {}", r.action_alignment))?;
        if h > alignment.max_horizon() {
            return Err(format!(
                "horizon {h} with action_alignment {}",
                alignment.name()
            ));
        }
        // Every candidate's fed actions are in the record (history slots first).
        let fed = |c: usize, f: usize| {
            let mut a = [0.0f32; STATE_DIM];
            let i = DecisionRecord::wm_action_index(c, f, 0);
            a.copy_from_slice(&r.wm_actions[i..i + STATE_DIM]);
            a
        };
        let t = nh + h;
        let mut advantages = [0.0f32; MAX_CANDIDATES];
        let outcome = imagine_aligned(
            alignment,
            &self.model,
            &mut self.workspace,
            &mut self.aligned,
            &plan_inputs,
            &fed,
            r.noise_seed,
            &settings,
            // The record holds only the candidates that were scored; a candidate's numbers do
            // not depend on how the batch was grouped, so one group of all of them replays it.
            b,
            &AtomicBool::new(false),
            AlignedScores {
                rewards: &mut self.rewards[..b * t],
                values: &mut self.values[..b * t],
                advantages: &mut advantages[..b],
                states: None,
            },
            &mut |_| GroupControl::Continue,
        )
        .map_err(|e| e.to_string())?;
        // Degraded means fewer scored than the batch held (the cost model's cut or an anytime
        // stop), so the label is checked against the counts, not copied from the record.
        let degraded = r.evaluated_candidates < r.n_candidates;
        let (chosen, reason) = choose(
            &advantages[..b],
            outcome.best,
            degraded,
            self.advantage_threshold,
        );
        Ok(ReplayOutcome {
            reason: reason as u32,
            chosen_index: chosen as u32,
            evaluated_candidates: b as u32,
            advantages,
        })
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_adapter_weights_are_read_from_the_effective_config() {
        let text = r#"DaemonConfig {
    model: ModelSection {
        weights: "/srv/model/model.safetensors",
        config: "/srv/model/config.yaml",
    },
    adapter: AdapterSection {
        weights: "/srv/adapter/model2_15_14.pth",
        command_mode: "reference-executor",
    },
}"#;
        assert_eq!(
            super::adapter_weights_in(text),
            Some("/srv/adapter/model2_15_14.pth".into())
        );
        // A path Debug had to escape is not guessed at; no section, no path.
        let escaped = text.replace("/srv/adapter/", r#"/srv/a\"b/"#);
        assert_eq!(super::adapter_weights_in(&escaped), None);
        assert_eq!(super::adapter_weights_in("DaemonConfig {}"), None);
    }
}
