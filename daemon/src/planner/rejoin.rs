//! What the plugin's robot state made the next trajectory join, counted and logged from the I/O
//! thread (rate-limited: its stderr write can block): re-plans from the measured state
//! (`Status.replans`) and trajectories continued onto the one published before a refused one.

use shm_types::RobotState;

use super::log_limit::LogLimit;

/// The counts and when each kind was last logged [ns].
#[derive(Debug, Default)]
pub struct RejoinLog {
    replans: u64,
    rechains: u64,
    replan_logged: LogLimit,
    rechain_logged: LogLimit,
}

impl RejoinLog {
    /// Re-plans from the measured state so far.
    pub fn replans(&self) -> u64 {
        self.replans
    }

    /// Refused trajectories whose successor continued the one published before them.
    pub fn rechains(&self) -> u64 {
        self.rechains
    }

    /// The plugin executes nothing of ours: the next trajectory starts from the measured state.
    pub fn replanned(&mut self, r: &RobotState) {
        self.replans += 1;
        if self.replan_logged.due(shm_types::services::monotonic_ns()) {
            tracing::info!(
                active = r.active_decision_seq,
                refused = r.last_refused_decision_seq,
                refusal_code = r.last_refusal_code,
                plugin_status = r.plugin_status,
                total = self.replans,
                "plugin is not executing our last trajectory: re-planning from the measured state"
            );
        }
    }

    /// The plugin refused our last trajectory and executes, holds or will activate the one
    /// published before it: the next trajectory continues that one.
    pub fn rechained(&mut self, r: &RobotState) {
        self.rechains += 1;
        if self.rechain_logged.due(shm_types::services::monotonic_ns()) {
            tracing::info!(
                active = r.active_decision_seq,
                refused = r.last_refused_decision_seq,
                refusal_code = r.last_refusal_code,
                plugin_status = r.plugin_status,
                total = self.rechains,
                "plugin refused our last trajectory: continuing the one published before it"
            );
        }
    }
}
