//! The bridge from the planner's decisions and the I/O thread's inputs to the MCAP logger's
//! queues: copies into preallocated slots, never blocks, counts what it drops.

use shm_types::limits::{ACTION_DIM, MAX_CANDIDATES};
use shm_types::services::Stream;
use shm_types::{LatentFrame, RobotState, Status, TaskEmbedding, ValidationError};

use crate::io::IoObserver;
use crate::planner::outbox::{DecisionInfo, DecisionObserver};
use weaver_decision::schedule::schedule_code;
use weaver_log::record::DecisionRecord;
use weaver_log::{LogProducers, MAX_FRAMES, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};
use weaver_model::ScheduleKind;

/// Sampler facts every record repeats (replay inputs).
#[derive(Debug, Clone, Copy)]
pub struct RecordSettings {
    pub n_memory: usize,
    pub n_history: usize,
    pub horizon_frames: usize,
    pub stagger_width: usize,
    pub schedule: ScheduleKind,
    pub discount: f32,
    /// Action-slot convention the planner stages inputs with.
    pub action_alignment: weaver_decision::alignment::ActionAlignment,
}

/// Rejections per input stream, with a rate-limited log line (logging is I/O; a flood of bad
/// input must not turn the I/O thread into a printer).
#[derive(Debug, Default, Clone, Copy)]
pub struct RejectionCounters {
    pub per_stream: [u64; 6],
    last_log_ns: [u64; 6],
}

/// Feeds the logger; `None` producers (logging off) still count rejections.
pub struct LogObserver {
    producers: Option<LogProducers>,
    settings: RecordSettings,
    task_seq: u64,
    /// `trial_id` of the newest frame seen (the trial decisions are planned in).
    trial_id: u64,
    pub rejections: RejectionCounters,
}

impl LogObserver {
    pub fn new(producers: Option<LogProducers>, settings: RecordSettings) -> Self {
        Self {
            producers,
            settings,
            task_seq: 0,
            trial_id: 0,
            rejections: RejectionCounters::default(),
        }
    }

    /// Records the logger lost so far: refused by full queues or lost to I/O failures
    /// (`Status::log_records_dropped`).
    pub fn dropped(&self) -> u64 {
        self.producers.as_ref().map_or(0, |p| p.lost_records())
    }
}

/// Prints what the logger reports at shutdown: an operator sees a lossy log at the stop, not
/// only in the `error!` lines of the moment the disk failed.
pub fn log_shutdown_report(report: &weaver_log::LogReport) {
    let s = &report.stats;
    let dropped: u64 = report.dropped.iter().sum();
    let lost: u64 = s.lost.iter().sum();
    if dropped > 0 || lost > 0 || s.write_errors > 0 {
        tracing::warn!(
            files = report.files.len(),
            decisions_written = s.written[0],
            queue_full = dropped,
            decisions_lost_io = s.lost[0],
            lost_io = lost,
            abandoned_unflushed = s.abandoned.iter().sum::<u64>(),
            write_errors = s.write_errors,
            "decision log finished with lost records"
        );
    } else {
        tracing::info!(
            files = report.files.len(),
            decisions_written = s.written[0],
            flushes = s.flushes,
            "decision log finished"
        );
    }
}

/// Fills a record from what the planner reported.
pub fn fill_record(
    r: &mut DecisionRecord,
    info: &DecisionInfo<'_>,
    s: &RecordSettings,
    task_seq: u64,
    trial_id: u64,
) {
    let d = info.decision;
    let b = info.batch;
    r.clear();
    r.batch_seq = d.batch_seq;
    r.frame_seq = d.frame_seq;
    r.batch_stamp_ns = b.header.stamp_ns;
    r.deadline_ns = d.deadline_ns;
    r.received_ns = d.received_ns;
    r.compute_start_ns = d.compute_start_ns;
    r.compute_end_ns = d.compute_end_ns;
    r.published_ns = if info.late { 0 } else { d.published_ns };
    r.noise_seed = d.noise_seed;
    r.instruction_id = b.instruction_id;
    r.task_seq = task_seq;
    r.trial_id = trial_id;
    r.action_alignment = s.action_alignment.code();
    let m = info.memory_frame_seqs.len().min(MAX_MEMORY_FRAMES);
    r.memory_frame_seqs[..m].copy_from_slice(&info.memory_frame_seqs[..m]);
    let nh = info.history_frame_seqs.len().min(MAX_HISTORY_FRAMES);
    r.history_frame_seqs[..nh].copy_from_slice(&info.history_frame_seqs[..nh]);
    r.reason = d.reason;
    r.chosen_index = d.chosen_index;
    r.model_reason = info.built.reason;
    r.model_chosen_index = info.built.chosen_index;
    r.late = info.late as u32;
    r.n_candidates = d.n_candidates;
    r.evaluated_candidates = d.evaluated_candidates;
    r.n_steps = b.n_steps.min(shm_types::limits::MAX_CHUNK_STEPS as u32);
    r.n_memory = m as u32;
    r.n_history = nh as u32;
    r.horizon_frames = s.horizon_frames as u32;
    r.n_frames = (s.n_history + s.horizon_frames).min(MAX_FRAMES) as u32;
    r.denoise_steps = d.denoise_steps;
    r.stagger_width = s.stagger_width as u32;
    r.schedule = schedule_code(s.schedule);
    r.discount = s.discount;
    r.model_id = d.model_id;
    r.advantages = d.advantages;
    r.chunks = b.chunks;
    r.trajectory = d.trajectory;
    r.motion = info.motion;
    if let Some((job, result)) = info.computed {
        let frames = (r.n_frames as usize).min(result.scored_frames.max(r.n_frames as usize));
        r.history_actions[..nh * ACTION_DIM]
            .copy_from_slice(&job.history_actions[..nh * ACTION_DIM]);
        for c in 0..result.candidates.min(MAX_CANDIDATES) {
            for f in 0..frames {
                r.rewards[DecisionRecord::frame_index(c, f)] = result.rewards[c][f];
                r.values[DecisionRecord::frame_index(c, f)] = result.values[c][f];
            }
            for f in 0..frames {
                let action = s.action_alignment.fed_action(
                    &job.history_actions,
                    &result.wm_actions[c],
                    s.n_history,
                    f,
                );
                let i = DecisionRecord::wm_action_index(c, f, 0);
                r.wm_actions[i..i + ACTION_DIM].copy_from_slice(action);
            }
        }
    }
}

impl DecisionObserver for LogObserver {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        // A staged job's own task and trial (either may have changed while it computed).
        let (task_seq, trial_id) = info
            .staged
            .map_or((self.task_seq, self.trial_id), |s| (s.task_seq, s.trial_id));
        let settings = self.settings;
        if let Some(p) = &mut self.producers {
            p.decisions
                .push_with(|r| fill_record(r, info, &settings, task_seq, trial_id));
        }
    }
}

impl IoObserver for LogObserver {
    fn on_frame(&mut self, frame: &LatentFrame) {
        self.trial_id = frame.trial_id;
        if let Some(p) = &mut self.producers {
            p.frames.push(frame);
        }
    }

    fn on_task(&mut self, task: &TaskEmbedding) {
        self.task_seq = task.header.seq;
        if let Some(p) = &mut self.producers {
            p.tasks.push(task);
        }
    }

    fn on_robot_state(&mut self, state: &RobotState) {
        if let Some(p) = &mut self.producers {
            p.robot_states.push(state);
        }
    }

    fn on_status(&mut self, status: &Status) {
        if let Some(p) = &mut self.producers {
            p.statuses.push(status);
        }
    }

    fn log_records_dropped(&self) -> u64 {
        self.dropped()
    }

    fn log_state(&self) -> shm_types::LogState {
        self.producers
            .as_ref()
            .map_or(shm_types::LogState::Off, |p| p.state())
    }

    fn on_rejection(&mut self, stream: Stream, error: &ValidationError) {
        let i = Stream::ALL.iter().position(|s| *s == stream).unwrap_or(0);
        self.rejections.per_stream[i] += 1;
        let now = shm_types::services::monotonic_ns();
        if now.saturating_sub(self.rejections.last_log_ns[i]) >= 1_000_000_000 {
            self.rejections.last_log_ns[i] = now;
            tracing::warn!(
                stream = stream.suffix(),
                total = self.rejections.per_stream[i],
                code = error.code(),
                "rejected input: {error}"
            );
        }
    }
}
