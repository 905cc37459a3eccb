//! Planning entry points: imagine h frames for B candidates and score them (doc Appendix B).
//!
//! Cached path (production): the prefix (memory + history) does not depend on the candidates, so it
//! runs once at batch 1 and writes its temporal K/V; every denoising step then runs only the h
//! future frames of all B candidates, reading that shared cache. Uncached path: the whole sequence
//! per candidate per step, as the reference does without the cache (kept as the equivalence oracle).

use std::sync::atomic::AtomicBool;

use super::blocks::{KvMode, Pass};
use super::config::{
    ModelConfig, ScheduleKind, MAX_DENOISE_STEPS, MAX_STAGGER_WIDTH, MAX_TEMPORAL_POSITIONS,
};
use super::error::ModelError;
use super::forward::{decode, embed, trunk, Tap};
use super::heads::{advantage, argmax_first, pool_patches, score_frames, HeadInputs, HeadScratch};
use super::sampler::{euler, schedule_rows, schedule_tau, GaussianRng};
use super::workspace::{Workspace, MAX_THREADS};
use super::WeaverModel;

mod stage;
use stage::{staging, FlowTime};

/// Context and candidates of one decision (borrowed; normalised states/actions).
#[derive(Debug, Clone, Copy)]
pub struct PlanInputs<'a> {
    /// Memory latents [M][K][P][F], oldest first.
    pub memory_latents: &'a [f32],
    /// Memory states [M][n_s].
    pub memory_states: &'a [f32],
    /// History latents [n_h][K][P][F].
    pub history_latents: &'a [f32],
    /// History states [n_h][n_s].
    pub history_states: &'a [f32],
    /// Executed actions in the history slots [n_h][n_a].
    pub history_actions: &'a [f32],
    /// Task embedding [task_dim].
    pub task: &'a [f32],
    /// Candidate actions for the future slots [B][h][n_a].
    pub candidate_actions: &'a [f32],
    /// Per-candidate action of the last history slot [B][n_a], replacing
    /// `history_actions`' last row for that candidate (the training action slots: the action
    /// *leaving* the newest frame is the candidate's first). The cached path then shares the
    /// prefix up to the newest frame and runs that frame once per candidate.
    pub last_history_actions: Option<&'a [f32]>,
}

/// Where the initial noise x₀ of the future frames comes from.
#[derive(Debug, Clone, Copy)]
pub enum NoiseSource<'a> {
    /// Given draws in the fixture layout: latents [B][n_h + h][K][P][F], states [B][n_h + h][n_s];
    /// only the future slots are read.
    Explicit {
        /// Latent draws.
        latents: &'a [f32],
        /// State draws.
        states: &'a [f32],
    },
    /// Drawn from [`GaussianRng`] with this seed, in order: per candidate, per future frame,
    /// the K·P·F latents then the n_s states.
    Seeded(u64),
}

/// Per-call settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSettings {
    /// Candidates B (≤ workspace `b_max`).
    pub batch: usize,
    /// Imagined frames h (≤ workspace `h_max`).
    pub horizon_frames: usize,
    /// Denoising steps S.
    pub denoise_steps: usize,
    /// Stagger width w.
    pub stagger_width: usize,
    /// Schedule shape.
    pub schedule: ScheduleKind,
    /// Use the shared prefix KV cache (production) or recompute everything (oracle).
    pub use_kv_cache: bool,
    /// Threads of the model's worker pool (0 = one per CPU of the process's affinity). Results are bit-identical at any
    /// count, and warm calls allocate nothing at any count.
    pub threads: usize,
}

impl PlanSettings {
    /// Settings from the config (S, w, schedule), cached, single-threaded.
    pub fn from_config(cfg: &ModelConfig, batch: usize, horizon_frames: usize) -> Self {
        Self {
            batch,
            horizon_frames,
            denoise_steps: cfg.val_steps,
            stagger_width: cfg.stagger,
            schedule: cfg.schedule,
            use_kv_cache: true,
            threads: 1,
        }
    }
}

/// Result of one decision; the tensors stay in the workspace (`rewards()`, `values()`, …).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanScores {
    /// Index of the chosen candidate (argmax advantage, first on ties).
    pub best: usize,
    /// Its advantage.
    pub best_advantage: f32,
    /// Network evaluations performed per candidate (S + w·(h − 1)).
    pub evaluations: usize,
    /// Candidates imagined and scored (`batch`, or fewer when [`imagine_in_groups`] stopped
    /// early); `best` is among them.
    pub scored: usize,
}

/// What [`imagine_in_groups`] does after a group: go on, or publish what is scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupControl {
    /// Imagine the next group.
    Continue,
    /// Stop; the result holds the candidates scored so far.
    Stop,
}

fn check_len(what: &'static str, got: &[f32], expected: usize) -> Result<(), ModelError> {
    if got.len() != expected {
        return Err(ModelError::InputLength {
            what,
            expected,
            got: got.len(),
        });
    }
    if let Some(index) = got.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::NonFinite { what, index });
    }
    Ok(())
}

fn check_setting(what: &'static str, got: usize, min: usize, max: usize) -> Result<(), ModelError> {
    if got < min || got > max {
        return Err(ModelError::Setting {
            what,
            got,
            min,
            max,
        });
    }
    Ok(())
}

fn validate(
    model: &WeaverModel,
    ws: &Workspace,
    inp: &PlanInputs<'_>,
    s: &PlanSettings,
) -> Result<(), ModelError> {
    let c = &model.cfg;
    if ws.shape_key != model.shape_key() {
        return Err(ModelError::WorkspaceMismatch);
    }
    check_setting("batch", s.batch, 1, ws.b_max)?;
    check_setting(
        "horizon_frames",
        s.horizon_frames,
        1,
        ws.h_max.min(MAX_TEMPORAL_POSITIONS - c.prefix_frames()),
    )?;
    check_setting("denoise_steps", s.denoise_steps, 1, MAX_DENOISE_STEPS)?;
    check_setting("stagger_width", s.stagger_width, 0, MAX_STAGGER_WIDTH)?;
    check_setting("threads", s.threads, 0, MAX_THREADS)?;
    s.schedule
        .check()
        .map_err(|(field, _, reason)| ModelError::Schedule { field, reason })?;
    if inp.last_history_actions.is_some() && s.use_kv_cache && !ws.has_candidate_tails() {
        return Err(ModelError::Setting {
            what: "last_history_actions (workspace lacks candidate tail buffers)",
            got: 0,
            min: 1,
            max: 1,
        });
    }
    if !s.use_kv_cache && !ws.uncached {
        return Err(ModelError::Setting {
            what: "use_kv_cache (workspace lacks uncached buffers)",
            got: 0,
            min: 1,
            max: 1,
        });
    }
    let kpf = c.latent_per_frame();
    check_len("memory_latents", inp.memory_latents, c.n_memory * kpf)?;
    check_len("memory_states", inp.memory_states, c.n_memory * c.n_states)?;
    check_len("history_latents", inp.history_latents, c.n_history * kpf)?;
    check_len(
        "history_states",
        inp.history_states,
        c.n_history * c.n_states,
    )?;
    check_len(
        "history_actions",
        inp.history_actions,
        c.n_history * c.n_actions,
    )?;
    check_len("task", inp.task, model.task_dim())?;
    if let Some(last) = inp.last_history_actions {
        check_len("last_history_actions", last, s.batch * c.n_actions)?;
    }
    check_len(
        "candidate_actions",
        inp.candidate_actions,
        s.batch * s.horizon_frames * c.n_actions,
    )
}

/// Stage the batch-1 prefix (memory frames with zero action, then history) at τ = 1.
fn stage_prefix(model: &WeaverModel, ws: &mut Workspace, inp: &PlanInputs<'_>) {
    let c = &model.cfg;
    let (m, nh) = (c.n_memory, c.n_history);
    let (mut st, _, _) = staging(c, ws);
    st.frames(
        0,
        m,
        inp.memory_latents,
        inp.memory_states,
        None,
        FlowTime::Clean,
    );
    st.frames(
        m,
        nh,
        inp.history_latents,
        inp.history_states,
        Some(inp.history_actions),
        FlowTime::Clean,
    );
}

/// Stage the newest history frame once per candidate `first .. first + count` (staged frames
/// 0 .. count) at τ = 1, each with its own last history action `last` [B][n_a].
fn stage_tail(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    last: &[f32],
    first: usize,
    count: usize,
) {
    let c = &model.cfg;
    let (kpf, ns, na, nh) = (c.latent_per_frame(), c.n_states, c.n_actions, c.n_history);
    let (mut st, _, _) = staging(c, ws);
    for j in 0..count {
        let bi = first + j;
        st.frames(
            j,
            1,
            &inp.history_latents[(nh - 1) * kpf..nh * kpf],
            &inp.history_states[(nh - 1) * ns..nh * ns],
            Some(&last[bi * na..(bi + 1) * na]),
            FlowTime::Clean,
        );
    }
}

/// Fill the rollout: history slots from the inputs, future slots with x₀.
fn init_rollout(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    noise: &NoiseSource<'_>,
    b: usize,
    h: usize,
) -> Result<(), ModelError> {
    let c = &model.cfg;
    let (kpf, ns, nh) = (c.latent_per_frame(), c.n_states, c.n_history);
    let t = nh + h;
    if let NoiseSource::Explicit { latents, states } = noise {
        check_len("noise latents", latents, b * t * kpf)?;
        check_len("noise states", states, b * t * ns)?;
    }
    let mut rng = match noise {
        NoiseSource::Seeded(seed) => Some(GaussianRng::new(*seed)),
        NoiseSource::Explicit { .. } => None,
    };
    for bi in 0..b {
        let lat = &mut ws.roll_lat[bi * t * kpf..(bi + 1) * t * kpf];
        let st = &mut ws.roll_state[bi * t * ns..(bi + 1) * t * ns];
        lat[..nh * kpf].copy_from_slice(inp.history_latents);
        st[..nh * ns].copy_from_slice(inp.history_states);
        match (noise, rng.as_mut()) {
            (NoiseSource::Explicit { latents, states }, _) => {
                lat[nh * kpf..].copy_from_slice(&latents[(bi * t + nh) * kpf..(bi + 1) * t * kpf]);
                st[nh * ns..].copy_from_slice(&states[(bi * t + nh) * ns..(bi + 1) * t * ns]);
            }
            (NoiseSource::Seeded(_), Some(rng)) => {
                for i in nh..t {
                    rng.fill(&mut lat[i * kpf..(i + 1) * kpf]);
                    rng.fill(&mut st[i * ns..(i + 1) * ns]);
                }
            }
            (NoiseSource::Seeded(_), None) => {}
        }
    }
    Ok(())
}

/// Stage the future frames of candidate `bi` at staged frame `fi0` ..: latents and states from
/// the rollout, the candidate's actions, τ from schedule row `m`.
fn stage_future(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    s: &PlanSettings,
    bi: usize,
    fi0: usize,
    m: usize,
) {
    let c = &model.cfg;
    let (kpf, ns, na, nh, h) = (
        c.latent_per_frame(),
        c.n_states,
        c.n_actions,
        c.n_history,
        s.horizon_frames,
    );
    let t = nh + h;
    let (mut st, roll_lat, roll_state) = staging(c, ws);
    st.frames(
        fi0,
        h,
        &roll_lat[(bi * t + nh) * kpf..(bi + 1) * t * kpf],
        &roll_state[(bi * t + nh) * ns..(bi + 1) * t * ns],
        Some(&inp.candidate_actions[bi * h * na..(bi + 1) * h * na]),
        FlowTime::Schedule {
            settings: s,
            row: m,
        },
    );
}

/// Euler-update the future frames whose τ changes between rows m and m+1, for candidates
/// `first .. first + count`. Velocities of candidate `first + j`'s future frame i are at vel
/// frame `j · out_frames + out_skip + i`.
#[allow(clippy::too_many_arguments)]
fn euler_step(
    model: &WeaverModel,
    ws: &mut Workspace,
    s: &PlanSettings,
    m: usize,
    out_frames: usize,
    out_skip: usize,
    first: usize,
    count: usize,
) {
    let c = &model.cfg;
    let (kpf, ns, nh, h) = (
        c.latent_per_frame(),
        c.n_states,
        c.n_history,
        s.horizon_frames,
    );
    let t = nh + h;
    for i in 0..h {
        let tau = schedule_tau(s.schedule, s.denoise_steps, s.stagger_width, m, i);
        let next = schedule_tau(s.schedule, s.denoise_steps, s.stagger_width, m + 1, i);
        if tau == next {
            continue;
        }
        let dt = next - tau;
        for j in 0..count {
            let vf = j * out_frames + out_skip + i;
            let rf = (first + j) * t + nh + i;
            euler(
                &mut ws.roll_lat[rf * kpf..(rf + 1) * kpf],
                &ws.vel_lat[vf * kpf..(vf + 1) * kpf],
                dt,
            );
            euler(
                &mut ws.roll_state[rf * ns..(rf + 1) * ns],
                &ws.vel_state[vf * ns..(vf + 1) * ns],
                dt,
            );
        }
    }
}

/// Imagine `settings.horizon_frames` frames for each of `settings.batch` candidates and score them.
/// After one warm-up call with the same or larger sizes (and the same thread count), performs
/// no heap allocation.
pub fn imagine_and_score(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    noise: &NoiseSource<'_>,
    s: &PlanSettings,
    cancel: &AtomicBool,
) -> Result<PlanScores, ModelError> {
    imagine_in_groups(model, ws, inp, noise, s, s.batch, cancel, &mut |_| {
        GroupControl::Continue
    })
}

/// Candidates the daemon imagines per group in anytime planning: small enough that a loaded
/// machine still finishes a group before the deadline, large enough that a group keeps two
/// threads busy. (`weaver-bench` times decisions in these groups by default, as the daemon runs
/// them.)
pub const ANYTIME_GROUP: usize = 2;

/// [`imagine_and_score`] for anytime planning: on the cached path the candidates are imagined
/// `group` at a time (after the shared prefix), each group scored as it completes, and
/// `after_group(scored so far)` decides whether to go on (it is also called with 0 once the
/// prefix is done, to start a clock; that answer is ignored, one group always runs). Every candidate's numbers are
/// bit-identical to a single-group call (the tiles and heads never mix candidates), so
/// stopping early only leaves later candidates out. The uncached oracle ignores `group`.
#[allow(clippy::too_many_arguments)]
pub fn imagine_in_groups(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    noise: &NoiseSource<'_>,
    s: &PlanSettings,
    group: usize,
    cancel: &AtomicBool,
    after_group: &mut dyn FnMut(usize) -> GroupControl,
) -> Result<PlanScores, ModelError> {
    validate(model, ws, inp, s)?;
    let c = &model.cfg;
    let (b, h) = (s.batch, s.horizon_frames);
    let (nh, tp) = (c.n_history, c.prefix_frames());
    init_rollout(model, ws, inp, noise, b, h)?;
    ws.set_threads(s.threads);
    let evaluations = schedule_rows(s.denoise_steps, s.stagger_width, h) - 1;
    let mut scored = 0;
    if s.use_kv_cache {
        // With a per-candidate last history action, the newest frame leaves the shared prefix
        // and runs once per candidate (a tail pass), reading the shared frames' K/V.
        let tail = inp.last_history_actions;
        let shared = tp - usize::from(tail.is_some());
        stage_prefix(model, ws, inp);
        let prefix = Pass {
            batch: 1,
            frames: shared,
            pos0: 0,
            kv: KvMode::Write,
            cached: 0,
            tail: false,
        };
        if shared > 0 {
            embed(model, ws, &prefix, c.n_memory);
            trunk(model, ws, &prefix, cancel, None)?;
        }
        let _ = after_group(0);
        let group = group.clamp(1, b);
        while scored < b {
            let count = group.min(b - scored);
            if let Some(last) = tail {
                stage_tail(model, ws, inp, last, scored, count);
                let tail_pass = Pass {
                    batch: count,
                    frames: 1,
                    pos0: shared,
                    kv: KvMode::WriteTail,
                    cached: shared,
                    tail: false,
                };
                embed(model, ws, &tail_pass, c.n_memory.saturating_sub(shared));
                trunk(model, ws, &tail_pass, cancel, None)?;
            }
            let fut = Pass {
                batch: count,
                frames: h,
                pos0: tp,
                kv: KvMode::Read,
                cached: shared,
                tail: tail.is_some(),
            };
            for m in 0..evaluations {
                for j in 0..count {
                    stage_future(model, ws, inp, s, scored + j, j * h, m);
                }
                embed(model, ws, &fut, 0);
                trunk(model, ws, &fut, cancel, None)?;
                decode(model, ws, &fut, 0);
                euler_step(model, ws, s, m, h, 0, scored, count);
            }
            score(model, ws, inp, scored, count, h);
            scored += count;
            if scored < b && after_group(scored) == GroupControl::Stop {
                break;
            }
        }
    } else {
        let full = Pass {
            batch: b,
            frames: tp + h,
            pos0: 0,
            kv: KvMode::Off,
            cached: 0,
            tail: false,
        };
        for m in 0..evaluations {
            // History slots of the rollout equal the inputs, so every candidate's prefix is the
            // batch-1 prefix copied.
            stage_prefix(model, ws, inp);
            let (kpf, ns, na) = (c.latent_per_frame(), c.n_states, c.n_actions);
            for bi in 0..b {
                let base = bi * (tp + h);
                if bi > 0 {
                    ws.st_lat.copy_within(0..tp * kpf, base * kpf);
                    ws.st_state.copy_within(0..tp * ns, base * ns);
                    ws.st_action.copy_within(0..tp * na, base * na);
                    ws.st_tau.copy_within(0..tp, base);
                }
                if let Some(last) = inp.last_history_actions {
                    let f = base + tp - 1;
                    ws.st_action[f * na..(f + 1) * na]
                        .copy_from_slice(&last[bi * na..(bi + 1) * na]);
                }
                stage_future(model, ws, inp, s, bi, base + tp, m);
            }
            embed(model, ws, &full, c.n_memory);
            trunk(model, ws, &full, cancel, None)?;
            decode(model, ws, &full, c.n_memory);
            euler_step(model, ws, s, m, nh + h, nh, 0, b);
        }
        score(model, ws, inp, 0, b, h);
        scored = b;
    }
    ws.last = (scored, h);
    let best = argmax_first(&ws.advantages[..scored]);
    Ok(PlanScores {
        best,
        best_advantage: ws.advantages[best],
        evaluations,
        scored,
    })
}

/// Reward, critic and advantage of candidates `first .. first + count` into
/// ws.rewards/values/advantages, one candidate per head call (its n_h + h frames), so a
/// candidate's scores never depend on which others were scored with it.
fn score(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    first: usize,
    count: usize,
    h: usize,
) {
    let c = &model.cfg;
    let (nh, na, kpf, ns) = (c.n_history, c.n_actions, c.latent_per_frame(), c.n_states);
    let t = nh + h;
    for bi in first..first + count {
        let acts = &mut ws.head_actions[..t * na];
        acts[..nh * na].copy_from_slice(inp.history_actions);
        if let Some(last) = inp.last_history_actions {
            acts[(nh - 1) * na..nh * na].copy_from_slice(&last[bi * na..(bi + 1) * na]);
        }
        acts[nh * na..].copy_from_slice(&inp.candidate_actions[bi * h * na..(bi + 1) * h * na]);
        let hin = HeadInputs {
            latents: &ws.roll_lat[bi * t * kpf..(bi + 1) * t * kpf],
            states: &ws.roll_state[bi * t * ns..(bi + 1) * t * ns],
            actions: &ws.head_actions[..t * na],
            task: inp.task,
            n: t,
            views: c.views.len(),
            patches: c.patches,
            features: c.features,
        };
        pool_patches(&mut ws.head_pool, &hin);
        let mut scratch = HeadScratch {
            pool: &mut ws.head_pool,
            z: &mut ws.head_z,
            hid: &mut ws.head_hid,
            task_e: &mut ws.head_task,
            task_hid: &mut ws.head_task_hid,
        };
        let rewards = &mut ws.rewards[bi * t..(bi + 1) * t];
        score_frames(rewards, &model.weights.reward, &hin, &mut scratch);
        let values = &mut ws.values[bi * t..(bi + 1) * t];
        score_frames(values, &model.weights.critic, &hin, &mut scratch);
        ws.advantages[bi] = advantage(rewards, values, nh, h, c.discount);
    }
}

/// Inputs of one uncached network evaluation with explicit per-frame flow times.
#[derive(Debug, Clone, Copy)]
pub struct ForwardInputs<'a> {
    /// Memory latents [M][K][P][F] and states [M][n_s] (shared by the batch).
    pub memory_latents: &'a [f32],
    /// Memory states [M][n_s].
    pub memory_states: &'a [f32],
    /// Main-frame latents [B][T][K][P][F] (history then future).
    pub latents: &'a [f32],
    /// Main-frame states [B][T][n_s].
    pub states: &'a [f32],
    /// Main-frame actions [B][T][n_a].
    pub actions: &'a [f32],
    /// Flow time per main frame [B][T].
    pub tau: &'a [f32],
    /// Batch B.
    pub batch: usize,
    /// Main frames T = n_h + h.
    pub frames: usize,
}

/// One uncached evaluation; velocities of every main frame land in `ws.velocities()`.
/// `tap` observes the trunk (used against `trace.safetensors`).
pub fn evaluate_uncached(
    model: &WeaverModel,
    ws: &mut Workspace,
    inp: &ForwardInputs<'_>,
    threads: usize,
    cancel: &AtomicBool,
    tap: Tap<'_>,
) -> Result<(), ModelError> {
    let c = &model.cfg;
    let (kpf, ns, na, m, nh) = (
        c.latent_per_frame(),
        c.n_states,
        c.n_actions,
        c.n_memory,
        c.n_history,
    );
    let (b, t) = (inp.batch, inp.frames);
    if ws.shape_key != model.shape_key() {
        return Err(ModelError::WorkspaceMismatch);
    }
    check_setting(
        "frames",
        t,
        nh + 1,
        nh + ws.h_max.min(MAX_TEMPORAL_POSITIONS - c.prefix_frames()),
    )?;
    check_setting("threads", threads, 0, MAX_THREADS)?;
    let cap = if ws.uncached { ws.b_max } else { 0 };
    check_setting(
        "batch (uncached workspace)",
        b,
        1,
        cap.min(ws.max_frames / (m + t)),
    )?;
    check_len("memory_latents", inp.memory_latents, m * kpf)?;
    check_len("memory_states", inp.memory_states, m * ns)?;
    check_len("latents", inp.latents, b * t * kpf)?;
    check_len("states", inp.states, b * t * ns)?;
    check_len("actions", inp.actions, b * t * na)?;
    check_len("tau", inp.tau, b * t)?;
    let full = m + t;
    let (mut st, _, _) = staging(c, ws);
    for bi in 0..b {
        let fi0 = bi * full;
        st.frames(
            fi0,
            m,
            inp.memory_latents,
            inp.memory_states,
            None,
            FlowTime::Clean,
        );
        st.frames(
            fi0 + m,
            t,
            &inp.latents[bi * t * kpf..(bi + 1) * t * kpf],
            &inp.states[bi * t * ns..(bi + 1) * t * ns],
            Some(&inp.actions[bi * t * na..(bi + 1) * t * na]),
            FlowTime::Given(&inp.tau[bi * t..(bi + 1) * t]),
        );
    }
    ws.set_threads(threads);
    let pass = Pass {
        batch: b,
        frames: full,
        pos0: 0,
        kv: KvMode::Off,
        cached: 0,
        tail: false,
    };
    embed(model, ws, &pass, m);
    trunk(model, ws, &pass, cancel, tap)?;
    decode(model, ws, &pass, m);
    ws.last = (b, t - nh);
    Ok(())
}
