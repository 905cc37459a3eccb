//! Control-loop plugin: what a 1 kHz joint-position loop (libfranka, ros2_control) links to.
//!
//! [`Plugin::open`] starts a background I/O thread that owns the iceoryx2 ports (they are `!Send`):
//! it receives [`shm_types::PlanDecision`]s, copies each out of shared memory and checks the copy
//! ([`intake`]: message, sequence, the whole trajectory's shape with
//! [`weaver_limits::safety::validate_shape`]), then hands the trajectory over through a preallocated
//! lock-free [`exchange::TrajectoryExchange`]; it publishes the measured state the loop reports,
//! with what the plugin commands (`commanded_q`, `commanded_gripper`: where the daemon's next
//! trajectory starts at rest), executes and last refused, as [`shm_types::RobotState`]. The loop side,
//! [`Plugin::setpoint`] and [`Plugin::report_state`], is wait-free and allocation-free: atomics and
//! arithmetic, never a lock, syscall or I/O.
//!
//! Time: all of [`Plugin::setpoint`] happens at the plugin's own time, locked to the loop's ticks
//! and following the caller's clock only slowly: not at the raw `now_ns`, whose jitter would
//! reach the setpoints.
//!
//! Semantics of [`Plugin::setpoint`] (see [`motion`]): a trajectory is refused when it arrives
//! after its activation (never joined mid-motion) or too far ahead; at its activation it must join
//! what is commanded ([`weaver_limits::safety::validate_join`]: sample 0 near the commanded position, every
//! finite difference of the joined sequence inside the limits, on the running trajectory's grid);
//! a small start offset is blended out, never stepped. Between samples positions are interpolated
//! linearly; after the last sample it is held ([`PluginStatus::HoldingEnd`], or
//! [`PluginStatus::HoldingStale`] when no decision arrived within [`PluginConfig::stale_timeout_ns`]),
//! never extrapolated. Every refusal is whole, counted per [`RefusalReason`] and reported; the arm
//! keeps finishing what it does and then holds. A valid decision that carries no setpoints
//! (`trajectory.n_samples == 0`: the daemon's answer to a replayed batch, or a fallback before any
//! robot state) is no refusal: the loop keeps doing what it does and the feedback is unchanged.
//! Before the first `report_state` (inside the joint range) the command is NaN with
//! [`PluginStatus::NoState`] (never zeros). [`PluginCore`] is the same plugin without the I/O
//! thread, driven by the caller.

mod clock;
pub mod exchange;
pub mod ffi;
mod intake;
mod io;
pub mod motion;
mod shared;

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;

use shm_types::limits::ARM_JOINTS;
use shm_types::{PlanDecision, RobotState};

use exchange::MeasuredState;
use intake::Intake;
use motion::LoopSide;
pub(crate) use shared::{counter, Shared};
use weaver_limits::safety::{RefusalReason, TrajectoryLimits, TrajectoryRefusal};

/// What the plugin is doing; the return value of `setpoint` and `RobotState.plugin_status`.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PluginStatus {
    /// No trajectory yet: holding the first reported position.
    NoTrajectory = 0,
    /// Following a trajectory.
    Tracking = 1,
    /// The trajectory ran out; holding its last position; the daemon is alive.
    HoldingEnd = 2,
    /// Holding, and no decision arrived within the stale timeout (daemon gone or stalled): the
    /// end of a trajectory, or the first reported position when none ever came (a wrong root or
    /// domain, no daemon; the timeout then runs from the first call after open or a reset).
    HoldingStale = 3,
    /// Nothing reported yet: the command is NaN, not usable; the loop must not send it.
    NoState = 4,
}

impl PluginStatus {
    /// All values, in code order.
    pub const ALL: [PluginStatus; 5] = [
        Self::NoTrajectory,
        Self::Tracking,
        Self::HoldingEnd,
        Self::HoldingStale,
        Self::NoState,
    ];

    /// Decodes `RobotState.plugin_status` (`None` for a code this build does not know).
    pub fn from_u32(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// Stable snake-case name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::NoTrajectory => "no_trajectory",
            Self::Tracking => "tracking",
            Self::HoldingEnd => "holding_end",
            Self::HoldingStale => "holding_stale",
            Self::NoState => "no_state",
        }
    }
}

// The daemon refuses a `RobotState.plugin_status` at or above shm_types' count of codes.
const _: () = assert!(PluginStatus::NoState as u32 + 1 == shm_types::limits::PLUGIN_STATUS_CODES);
const _: () = assert!(PluginStatus::ALL.len() as u32 == shm_types::limits::PLUGIN_STATUS_CODES);
const _: () = {
    // `from_u32` indexes `ALL` by code: every value at its own code.
    let mut i = 0;
    while i < PluginStatus::ALL.len() {
        assert!(PluginStatus::ALL[i] as usize == i);
        i += 1;
    }
};

/// Configuration of the plugin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PluginConfig {
    /// What every trajectory must satisfy before it may become active (Franka Panda by default).
    pub trajectory: TrajectoryLimits,
    /// No decision for this long [ns] → holding is reported as stale.
    pub stale_timeout_ns: u64,
    /// `RobotState` publication period [ns] (the loop may report faster; the latest is sent).
    pub state_publish_period_ns: u64,
    /// A trajectory whose activation lies further ahead than this when it reaches the loop is
    /// refused ([`RefusalReason::TooEarly`]) [ns]. The daemon activates 2–50 ms after it begins
    /// building a decision (its measured publication cost and one loop tick), later only by the
    /// time its previous motion needs to stop (≤ one trajectory, ~1 s).
    pub max_activation_lead_ns: u64,
    /// The period the robot consumes commands at [ns] (one per cycle). The plugin's own time
    /// advances by whole periods per `setpoint` call (see [`Plugin::setpoint`]).
    pub loop_period_ns: u64,
    /// A clock reading more than this ahead of the plugin's time is implausible [ns]: ignored (the
    /// time runs on by one period), and a restart of the time base when it persists. Up to it, a
    /// step is followed as lost ticks.
    pub max_clock_step_ns: u64,
    /// Calls in a row that each skipped periods before the loop is taken for one slower than
    /// `loop_period_ns` and the plugin holds ([`LOOP_RATE_CALLS`] by default; 0 = never the
    /// check at all); a loop whose skipping calls are not in a row but keep coming (600–900 Hz)
    /// is caught by a leaky count ([`LOOP_RATE_SKIP_WEIGHT`], [`LOOP_RATE_SKIP_LIMIT`]). Only
    /// for a robot that takes each command when it is given, not on a fixed grid (a simulator):
    /// hardware that repeats the last command every period needs the check.
    pub loop_rate_calls: u32,
}

impl Default for PluginConfig {
    fn default() -> Self {
        Self {
            trajectory: TrajectoryLimits::default(),
            stale_timeout_ns: 1_500_000_000,
            state_publish_period_ns: 10_000_000,
            max_activation_lead_ns: 2_000_000_000,
            loop_period_ns: 1_000_000,
            max_clock_step_ns: 1_000_000_000,
            loop_rate_calls: LOOP_RATE_CALLS,
        }
    }
}

/// Counters since open (read with [`Plugin::stats`]; `WeaverPluginStats` in C).
///
/// C layout: fields are only ever appended. `weaver_plugin_stats` writes the first
/// [`PluginStats::V1_SIZE`] bytes (the layout before `decisions_without_setpoints`, what a binary
/// built against that header passes); `weaver_plugin_stats_sized` writes as many as the caller
/// says it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct PluginStats {
    /// Decisions received from iceoryx2:
    /// `decisions_rejected + trajectories_forwarded + decisions_without_setpoints`.
    pub decisions_received: u64,
    /// Decisions refused on the I/O side (message, sequence, trajectory shape).
    pub decisions_rejected: u64,
    /// Trajectories handed to the loop.
    pub trajectories_forwarded: u64,
    /// Trajectories that became active.
    pub trajectories_activated: u64,
    /// Trajectories refused by the loop (late, too early, off grid, not joining).
    pub switches_refused: u64,
    /// Forwarded trajectories replaced by a newer one before activation (pending in the loop,
    /// or handed over and not taken yet), or dropped by a reset:
    /// `trajectories_forwarded = trajectories_activated + switches_refused +
    /// trajectories_superseded` + the one pending, if any.
    pub trajectories_superseded: u64,
    /// `RobotState` messages published.
    pub states_published: u64,
    /// Refusals per [`RefusalReason`] code (index = code; index 0 unused). Their sum is
    /// `decisions_rejected + switches_refused`.
    pub refusals_by_reason: [u64; RefusalReason::CODES],
    /// Code of the last refusal (0 = none).
    pub last_refusal_code: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
    /// `header.seq` of the last refused decision (0 = none).
    pub last_refused_decision_seq: u64,
    /// `header.seq` of the decision being executed (0 = holding).
    pub active_decision_seq: u64,
    /// Valid decisions that carried no setpoints on purpose (`trajectory.n_samples == 0`: a
    /// replayed batch's answer, a fallback before any robot state, the daemon's answers while it
    /// shuts down): a no-op, not a refusal.
    /// Appended after the first layout (see [`PluginStats::V1_SIZE`]).
    pub decisions_without_setpoints: u64,
    /// `setpoint` clock readings the time base ignored as implausible (behind the plugin's time
    /// by more than half a period, or more than [`PluginConfig::max_clock_step_ns`] ahead): the
    /// time ran on by one period instead.
    pub clock_glitches: u64,
    /// Restarts of the time base because the caller's clock jumped (several agreeing implausible
    /// readings in a row): the active trajectory went on, on the new time, and the pending one
    /// (planned on the old) was dropped. Not counted: the start at open and after a reset.
    pub clock_resyncs: u64,
    /// Loop periods no `setpoint` call fell on (a call that came n periods after the previous
    /// one adds n − 1): lost packets of a 1 kHz loop, or a loop slower than its period.
    pub cycles_skipped: u64,
    /// Times the loop was taken for one slower than its period ([`PluginConfig::loop_period_ns`]:
    /// [`PluginConfig::loop_rate_calls`] calls in a row that each skipped, or skipping calls
    /// more often than one in [`LOOP_RATE_SKIP_WEIGHT`] + 1 until the leaky count reached
    /// [`LOOP_RATE_SKIP_LIMIT`]): the plugin then held its latest
    /// command and refused every trajectory (`PERIOD_OUT_OF_RANGE`) until the loop had called at
    /// its period again for [`LOOP_RATE_RECOVERY_CALLS`] calls.
    pub loop_rate_faults: u64,
    /// Reports the I/O thread did not publish: their `RobotState` failed its own validation in
    /// a field the daemon reads as a measurement (a non-finite `q` after the hold latched, a NaN
    /// gripper), so the daemon kept the previous state; [`PluginStats::last_state_fault`] says
    /// which field.
    pub states_refused: u64,
    /// Reports published with `dq` replaced by zeros: a non-finite measured velocity or one
    /// beyond shm_types' bound (what `RobotState::validate` refuses). The daemon plans from
    /// `commanded_q`, not `dq`, and keeps receiving the plugin's feedback (status, refusals);
    /// only the logged velocity is lost.
    pub states_dq_zeroed: u64,
    /// [`StateFault`] code of the last report counted in `states_refused` or
    /// `states_dq_zeroed` (0 = none).
    pub last_state_fault: u32,
    /// Explicit padding, zero.
    pub _pad1: u32,
}

/// Why a report could not be published as it was (`PluginStats::last_state_fault`,
/// `WEAVER_PLUGIN_STATE_FAULT_*`; stable codes).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateFault {
    /// Every report so far was published as is.
    None = 0,
    /// `dq` non-finite or beyond the bound: published with `dq` zeroed.
    Velocity = 1,
    /// `q` non-finite: not published.
    Position = 2,
    /// The measured gripper (or, before anything was commanded, the commanded one taken from
    /// it) non-finite: not published.
    Gripper = 3,
    /// Any other field of the message (not published).
    Message = 4,
}

impl StateFault {
    pub const ALL: [StateFault; 5] = [
        StateFault::None,
        StateFault::Velocity,
        StateFault::Position,
        StateFault::Gripper,
        StateFault::Message,
    ];

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| *f as u32 == code)
    }
}

/// Calls in a row that each skipped periods before the loop is taken for a slow one. A lost
/// packet makes one such call (libfranka's period then reads 2–3 ms); a loop at 500 or 100 Hz
/// makes every call one, and a hardware interface that repeats the command at 1 kHz turns each
/// into a jump and a standstill on the robot's grid.
pub const LOOP_RATE_CALLS: u32 = 3;

/// What one call that skipped periods weighs against the calls at the period in the plugin's
/// leaky count of skips: with 8, skipping calls that keep coming more often than one in 9 (a
/// loop slower than ~900 Hz) fill it, and the lost packets of a 1 kHz loop at a lower rate drain
/// away. A loop slower than its period by less (1.1 ms: one call in 10 skips) reads like a 1 kHz
/// loop losing that many packets: counted in [`PluginStats::cycles_skipped`], not refused.
pub const LOOP_RATE_SKIP_WEIGHT: u32 = 8;

/// Where the leaky count of skips takes the loop for a slow one: twelve skipping calls more than
/// the calls at the period drained (a burst of lost packets, four in ten cycles, stays far
/// below), reached by a 1.5 ms loop after 27 calls, a 1.25 ms one after 75, a 1.2 ms one after
/// 113 (`plugin_loop_rate`).
pub const LOOP_RATE_SKIP_LIMIT: u32 = 12 * LOOP_RATE_SKIP_WEIGHT;

/// Periods one call may come after the previous before it counts as a stall (handled like a slow
/// loop at once): libfranka stops the robot after about this many lost packets, so a longer gap
/// is a loop that stopped calling while the hardware kept the last command, and following it
/// would command the trajectory that far on in one step.
pub const LOOP_STALL_PERIODS: u64 = 20;

/// Calls in a row at the loop's period after which a slow loop counts as running at it again.
pub const LOOP_RATE_RECOVERY_CALLS: u32 = 100;

impl PluginStats {
    /// Bytes of the first C layout (up to `active_decision_seq`), `WEAVER_PLUGIN_STATS_V1_SIZE`.
    pub const V1_SIZE: usize = std::mem::offset_of!(PluginStats, decisions_without_setpoints);

    /// Refusals counted for `reason`.
    pub fn refused(&self, reason: RefusalReason) -> u64 {
        self.refusals_by_reason[reason as usize]
    }
}

/// Why [`Plugin::open`] failed.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    #[error("iceoryx2 setup: {0}")]
    Ipc(String),
    #[error("plugin I/O thread could not start: {0}")]
    Thread(String),
}

/// One setpoint for the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Joint position command `[7]` [rad]; NaN (unusable) with [`PluginStatus::NoState`].
    pub q_rad: [f64; ARM_JOINTS],
    /// Gripper closedness command [0, 1]; NaN with [`PluginStatus::NoState`].
    pub gripper: f64,
    pub status: PluginStatus,
}

/// What the plugin tells the daemon (the feedback fields of `RobotState`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PluginFeedback {
    /// `header.seq` of the decision being executed; 0 while holding.
    pub active_decision_seq: u64,
    /// The last refusal: reason and decision sequence.
    pub last_refusal: Option<(RefusalReason, u64)>,
    /// Refusals since open, every reason.
    pub refusals: u64,
}

impl Shared {
    fn stats(&self) -> PluginStats {
        let c = |i: usize| self.count(i);
        let by_code = self.refusals_by_code();
        let (code, seq) = self
            .last_refusal()
            .map_or((0, 0), |(r, seq)| (r.code(), seq));
        PluginStats {
            decisions_received: c(counter::RECEIVED),
            decisions_rejected: c(counter::REJECTED),
            trajectories_forwarded: c(counter::FORWARDED),
            trajectories_activated: c(counter::ACTIVATED),
            switches_refused: c(counter::REFUSED),
            trajectories_superseded: c(counter::SUPERSEDED),
            states_published: c(counter::PUBLISHED),
            refusals_by_reason: by_code,
            last_refusal_code: code,
            _pad0: 0,
            last_refused_decision_seq: seq,
            active_decision_seq: self.active_seq.load(Ordering::Relaxed),
            decisions_without_setpoints: c(counter::NO_SETPOINTS),
            clock_glitches: c(counter::CLOCK_GLITCHES),
            clock_resyncs: c(counter::CLOCK_RESYNCS),
            cycles_skipped: c(counter::CYCLES_SKIPPED),
            loop_rate_faults: c(counter::LOOP_RATE_FAULTS),
            states_refused: c(counter::STATES_REFUSED),
            states_dq_zeroed: c(counter::STATES_DQ_ZEROED),
            last_state_fault: self.last_state_fault.load(Ordering::Relaxed),
            _pad1: 0,
        }
    }

    fn feedback(&self) -> PluginFeedback {
        // The counts before the last refusal's name (see `Shared::refuse`).
        let refusals = self.refusals_by_code().iter().sum();
        PluginFeedback {
            active_decision_seq: self.active_seq.load(Ordering::Relaxed),
            last_refusal: self.last_refusal(),
            refusals,
        }
    }
}

/// The plugin. `setpoint` takes `&mut self`: one RT thread drives it.
pub struct Plugin {
    shared: Arc<Shared>,
    config: PluginConfig,
    rt: LoopSide,
    io: Option<JoinHandle<()>>,
}

impl Plugin {
    /// Opens the plugin in iceoryx2 domain `domain` with default configuration.
    pub fn open(domain: &str) -> Result<Self, PluginError> {
        Self::open_with(domain, PluginConfig::default())
    }

    /// Opens with an explicit configuration. Blocks until the I/O thread has created its ports
    /// (not real-time; call before the control loop starts).
    pub fn open_with(domain: &str, config: PluginConfig) -> Result<Self, PluginError> {
        Self::open_at(domain, None, config)
    }

    /// Opens under the deployment's iceoryx2 root directory (weaverd's `[ipc] root`; `None` =
    /// iceoryx2's default `/tmp/iceoryx2/`): a plugin on another root than the daemon's never
    /// sees its decisions.
    pub fn open_at(
        domain: &str,
        root: Option<&std::path::Path>,
        config: PluginConfig,
    ) -> Result<Self, PluginError> {
        let mut ipc =
            shm_types::WeaverIpc::new(domain).map_err(|e| PluginError::Ipc(e.to_string()))?;
        if let Some(root) = root {
            ipc = ipc
                .with_root(root)
                .map_err(|e| PluginError::Ipc(e.to_string()))?;
        }
        let shared = Arc::new(Shared::default());
        let rt = LoopSide::new(&shared);
        let io = io::spawn(ipc, config, Arc::clone(&shared))?;
        Ok(Self {
            shared,
            config,
            rt,
            io: Some(io),
        })
    }

    /// The command for the tick at which the caller read `now_ns` (CLOCK_MONOTONIC). Wait-free,
    /// allocation-free, no I/O.
    ///
    /// The command is taken at the plugin's own time, not at `now_ns`: it advances by whole
    /// [`PluginConfig::loop_period_ns`] per call (the rounded number of periods elapsed, so lost
    /// ticks are skipped; a call within half a period of the previous is the same tick) and
    /// follows `now_ns` only through a slow phase-locked correction, so the clock read's jitter
    /// never reaches the setpoints, a drift between the robot's and the host's clock is
    /// followed, and the time never runs backwards. An implausible reading (behind, or more
    /// than [`PluginConfig::max_clock_step_ns`] ahead) is ignored and counted
    /// ([`PluginStats::clock_glitches`]); one that persists restarts the time base
    /// ([`PluginStats::clock_resyncs`]): the active trajectory goes on, on the new time (the
    /// command stays continuous), and the pending one, planned on the old, is dropped.
    pub fn setpoint(&mut self, now_ns: u64) -> Setpoint {
        self.rt.setpoint(&self.shared, &self.config, now_ns)
    }

    /// Reports the measured state. Wait-free; the I/O thread publishes the latest one. The first
    /// report with every joint inside its position range (and a finite gripper) latches the
    /// position held until a trajectory arrives; until then `setpoint` is
    /// [`PluginStatus::NoState`].
    pub fn report_state(
        &mut self,
        q_rad: &[f64; ARM_JOINTS],
        dq_rad_s: &[f64; ARM_JOINTS],
        gripper: f64,
        now_ns: u64,
    ) {
        report(
            &mut self.rt,
            &self.shared,
            &self.config,
            q_rad,
            dq_rad_s,
            gripper,
            now_ns,
        );
    }

    /// Restarts the loop side: drops the active and pending trajectory (also one delivered but not
    /// yet taken) and latches the hold again at the next `report_state`, so the first command
    /// after it is the measured position. For a loop that stops and re-enters with the same
    /// handle (libfranka's `control()` after a reflex and `automaticErrorRecovery()`; the arm may
    /// have been moved meanwhile). Call it from the control thread while the loop is not
    /// running, like `setpoint`/`report_state` never concurrently with them. Wait-free,
    /// allocation-free, no I/O. Until the next report `setpoint` is [`PluginStatus::NoState`].
    /// The time base starts again at the next `setpoint`'s reading.
    pub fn reset(&mut self) {
        self.rt.reset(&self.shared);
    }

    /// Counters since open.
    pub fn stats(&self) -> PluginStats {
        self.shared.stats()
    }

    /// The counters' shared state, for a reader on another thread (the C handle's stats).
    pub(crate) fn shared_handle(&self) -> Arc<Shared> {
        Arc::clone(&self.shared)
    }

    /// What the daemon is told in `RobotState`.
    pub fn feedback(&self) -> PluginFeedback {
        self.shared.feedback()
    }

    /// Stops the I/O thread and releases the ports (also done on drop).
    pub fn close(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(io) = self.io.take() {
            let _ = io.join();
        }
    }
}

impl Drop for Plugin {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn report(
    rt: &mut LoopSide,
    shared: &Shared,
    config: &PluginConfig,
    q_rad: &[f64; ARM_JOINTS],
    dq_rad_s: &[f64; ARM_JOINTS],
    gripper: f64,
    now_ns: u64,
) {
    rt.on_report(&config.trajectory.joints, q_rad, gripper);
    let status = rt.status_code(shared, config, now_ns);
    shared.state.write(&MeasuredState {
        q_rad: *q_rad,
        dq_rad_s: *dq_rad_s,
        gripper,
        commanded_gripper: rt.commanded_gripper(gripper),
        commanded_q: rt.commanded_q(),
        stamp_ns: now_ns,
        status,
    });
}

/// The plugin without its I/O thread: the caller delivers decisions and drives the clock. The
/// decision path ([`PluginCore::deliver`], the I/O thread's code) and the loop path (`setpoint`,
/// `report_state`) are exactly those of [`Plugin`]; only iceoryx2 is left out. For tests,
/// simulators and integrators with their own transport.
pub struct PluginCore {
    shared: Shared,
    config: PluginConfig,
    intake: Intake,
    rt: LoopSide,
}

impl PluginCore {
    pub fn new(config: PluginConfig) -> Self {
        let shared = Shared::default();
        let intake = Intake::new(&shared);
        let rt = LoopSide::new(&shared);
        Self {
            shared,
            config,
            intake,
            rt,
        }
    }

    /// A decision received at `now_ns`, as the I/O thread processes it: forwarded to the loop,
    /// or refused whole (the refusal is also counted). The loop may still refuse it at arrival
    /// or activation (see `stats`/`feedback`). A valid decision without setpoints
    /// (`trajectory.n_samples == 0`, e.g. the daemon's answer to a replayed batch) is `Ok` and
    /// changes nothing the loop executes; it is neither forwarded nor refused.
    pub fn deliver(&mut self, d: &PlanDecision, now_ns: u64) -> Result<(), TrajectoryRefusal> {
        self.deliver_from(d, 0, now_ns)
    }

    /// [`Self::deliver`] from publisher port `publisher` (iceoryx2's id of the sending port): a
    /// decision from another port (a restarted daemon) starts the sequence afresh.
    pub fn deliver_from(
        &mut self,
        d: &PlanDecision,
        publisher: u128,
        now_ns: u64,
    ) -> Result<(), TrajectoryRefusal> {
        self.intake
            .deliver(&self.shared, &self.config, d, publisher, now_ns)
    }

    /// See [`Plugin::setpoint`].
    pub fn setpoint(&mut self, now_ns: u64) -> Setpoint {
        self.rt.setpoint(&self.shared, &self.config, now_ns)
    }

    /// See [`Plugin::report_state`].
    pub fn report_state(
        &mut self,
        q_rad: &[f64; ARM_JOINTS],
        dq_rad_s: &[f64; ARM_JOINTS],
        gripper: f64,
        now_ns: u64,
    ) {
        report(
            &mut self.rt,
            &self.shared,
            &self.config,
            q_rad,
            dq_rad_s,
            gripper,
            now_ns,
        );
    }

    /// See [`Plugin::reset`].
    pub fn reset(&mut self) {
        self.rt.reset(&self.shared);
    }

    pub fn stats(&self) -> PluginStats {
        self.shared.stats()
    }

    pub fn feedback(&self) -> PluginFeedback {
        self.shared.feedback()
    }

    pub fn config(&self) -> &PluginConfig {
        &self.config
    }

    /// The `RobotState` the plugin's I/O thread would publish now (sequence `seq`) for the
    /// latest report; `None` before the first.
    pub fn robot_state(&self, seq: u64) -> Option<RobotState> {
        let (reports, s) = self.shared.state.read()?;
        (reports > 0).then(|| io::robot_state_message(&self.shared, &s, seq))
    }
}
