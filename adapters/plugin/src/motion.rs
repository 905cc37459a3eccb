//! The real-time side of the plugin: which trajectory is executed, when a new one may join, and
//! the command at each instant. Touched only by the thread that calls `setpoint`.
//!
//! * All of it at the plugin's own time ([`super::clock`]), not at the caller's raw reading: the
//!   time base advances by whole periods per call and follows the caller's clock slowly. When it
//!   restarts because the caller's clock jumped, the active trajectory goes on, on the new time,
//!   and the pending one, planned on the old, is dropped ([`LoopSide::restart_on_clock_jump`]).
//! * A trajectory arrives pending. It is refused at once when its activation already passed (a
//!   late delivery: the loop already commanded past the instant it would join, so joining would
//!   start it mid-motion) or lies further ahead than [`PluginConfig::max_activation_lead_ns`].
//!   Late is also more than one period past the activation, at arrival or when it comes due: after
//!   a gap in the ticks (a restart after [`LoopSide::reset`], a stalled loop) the first tick would
//!   start it that far into its samples. Within one period it joins, as a loop ticking between the
//!   samples' instants does.
//! * At its activation it joins what is commanded then: the commanded positions at activation −
//!   2, − 1 periods and at activation ([`JoinState`]); onto a trajectory still moving it must be
//!   on that trajectory's sample grid. [`weaver_limits::safety::validate_join`] decides; a start offset
//!   (up to `max_join_offset_rad`) is blended out by [`executed_position`], exactly as validated;
//!   a blend still under way at the switch is continued by the new trajectory's
//!   ([`weaver_limits::join`]).
//!   The gripper is not blended: its sample 0 must be within one rate-limited step of the
//!   commanded gripper (the executed trajectory's, or the held one).
//! * The command interpolates the executed samples linearly; after the last one it holds it
//!   (never extrapolates). Before the first `report_state` inside the joint range there is
//!   nothing to hold: the command is NaN with [`PluginStatus::NoState`].

use std::sync::atomic::Ordering;

use shm_types::limits::{ARM_JOINTS, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;

use super::clock::{ClockEvent, LoopClock};
use super::exchange::ExchangeReader;
use super::shared::{counter, Shared};
use super::{PluginConfig, PluginStatus, Setpoint};
use weaver_limits::limits::JointLimits;
use weaver_limits::safety::{
    executed_len, executed_position, joins_on_grid, validate_join, JoinState, RefusalReason,
    StartBlend,
};

/// The trajectory being executed and how: its start-offset blend and executed length.
#[derive(Clone, Copy)]
struct Active {
    blend: StartBlend,
    /// Executed samples (≥ the trajectory's; longer while an offset is still blended out).
    len: usize,
    /// What it joined: commanded positions before its activation.
    joined: JoinState,
}

pub(crate) struct LoopSide {
    reader: ExchangeReader,
    active: Option<Active>,
    pending_valid: bool,
    /// Position held before the first trajectory `[8]` (latched by the first report).
    hold: [f64; SETPOINT_CHANNELS],
    hold_valid: bool,
    /// Time of the latest command given [ns]; `None` before the first.
    last_command_ns: Option<u64>,
    /// The executed trajectory was still moving at the latest command.
    moving: bool,
    /// Gripper of the latest command (NaN before the first).
    last_gripper: f64,
    /// Joints of the latest command [rad] (NaN before the first).
    last_q: [f64; ARM_JOINTS],
    /// The instant each call commands.
    clock: LoopClock,
    /// Calls in a row that skipped periods; a leaky count of skipping calls (each adds
    /// [`super::LOOP_RATE_SKIP_WEIGHT`], each call at the period takes one away: see
    /// [`Self::watch_rate`]); calls in a row at the period.
    skipping_calls: u32,
    skip_debt: u32,
    steady_calls: u32,
    /// The loop calls slower than its period: hold, start nothing (see [`Self::watch_rate`]).
    slow_loop: bool,
    /// The plugin's time of the first call since open, a reset or a restart of the time base:
    /// the stale timeout runs from it as well as from the last decision, so a plugin that never
    /// hears a daemon turns stale once, not at its first call.
    waiting_since_ns: Option<u64>,
}

impl LoopSide {
    pub(crate) fn new(shared: &Shared) -> Self {
        Self {
            reader: shared.exchange.reader(),
            active: None,
            pending_valid: false,
            hold: [0.0; SETPOINT_CHANNELS],
            hold_valid: false,
            last_command_ns: None,
            moving: false,
            last_gripper: f64::NAN,
            last_q: [f64::NAN; ARM_JOINTS],
            clock: LoopClock::default(),
            skipping_calls: 0,
            skip_debt: 0,
            steady_calls: 0,
            slow_loop: false,
            waiting_since_ns: None,
        }
    }

    /// The command for the tick at which the caller read `now_ns`. Wait-free, allocation-free,
    /// no I/O.
    pub(crate) fn setpoint(
        &mut self,
        shared: &Shared,
        config: &PluginConfig,
        now_ns: u64,
    ) -> Setpoint {
        // Everything below runs at the plugin's time, never at the raw reading.
        let now_ns = self.tick_clock(shared, config, now_ns);
        self.waiting_since_ns.get_or_insert(now_ns);
        // A due pending trajectory is activated before a newer one may replace it.
        self.activate_if_due(shared, config, now_ns);
        if shared.exchange.take(&mut self.reader) {
            self.arrive(shared, config, now_ns);
            self.activate_if_due(shared, config, now_ns);
        }
        let mut out = [f64::NAN; SETPOINT_CHANNELS];
        let status = match self.active {
            Some(active) => {
                let (p, running) = self.executed_at(shared, config, &active, now_ns);
                out = p;
                if running {
                    PluginStatus::Tracking
                } else {
                    // Finished: it keeps defining the held position (and the history a next
                    // trajectory joins), but nothing is being executed any more.
                    shared.active_seq.store(0, Ordering::Relaxed);
                    self.holding_status(shared, config, now_ns)
                }
            }
            None if self.hold_valid => {
                out = self.hold;
                self.latched_status(shared, config, now_ns)
            }
            None => PluginStatus::NoState,
        };
        self.moving = status == PluginStatus::Tracking;
        if status != PluginStatus::NoState {
            self.last_command_ns = Some(self.last_command_ns.map_or(now_ns, |t| t.max(now_ns)));
            self.last_gripper = out[ARM_JOINTS];
            self.last_q.copy_from_slice(&out[..ARM_JOINTS]);
        }
        let mut q_rad = [0.0; ARM_JOINTS];
        q_rad.copy_from_slice(&out[..ARM_JOINTS]);
        Setpoint {
            q_rad,
            gripper: out[ARM_JOINTS],
            status,
        }
    }

    /// A newer trajectory was just taken into the pending slot: it replaces the pending one when
    /// it passes [`Self::check_arrival`]. Refused, the pending one stays (a refused decision
    /// leaves the arm doing what it did), unless the I/O thread already published a newer one
    /// over its slot (that one supersedes it and is taken next tick).
    fn arrive(&mut self, shared: &Shared, config: &PluginConfig, now_ns: u64) {
        let replaced = self.pending_valid;
        if self.check_arrival(shared, config, now_ns) {
            if replaced {
                shared.bump(counter::SUPERSEDED);
            }
            self.pending_valid = true;
        } else if replaced && !shared.exchange.untake(&mut self.reader) {
            shared.bump(counter::SUPERSEDED);
            self.pending_valid = false;
        }
    }

    /// Whether a just-taken trajectory may stay pending; refuses (counts) one whose activation
    /// is already behind the latest command or more than one period behind `now_ns` (late), or
    /// too far ahead.
    fn check_arrival(&self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> bool {
        // SAFETY: `pending` is reader-owned and this is the reader.
        let slot = unsafe { shared.exchange.reader_slot(self.reader.pending) };
        let t_a = slot.trajectory.activation_ns;
        let reason = if self.slow_loop {
            Some(RefusalReason::PeriodOutOfRange)
        } else if t_a < self.last_command_ns.unwrap_or(now_ns)
            || past_first_interval(&slot.trajectory, now_ns)
        {
            Some(RefusalReason::Late)
        } else if t_a > now_ns.saturating_add(config.max_activation_lead_ns) {
            Some(RefusalReason::TooEarly)
        } else {
            None
        };
        if let Some(reason) = reason {
            shared.bump(counter::REFUSED);
            shared.refuse(reason, slot.decision_seq);
            return false;
        }
        true
    }

    /// Executed position `[8]` of `active` at `t_ns` (linear between executed samples, the joined
    /// history before its activation, the last sample after its end) and whether it still moves.
    fn executed_at(
        &self,
        shared: &Shared,
        config: &PluginConfig,
        active: &Active,
        t_ns: u64,
    ) -> ([f64; SETPOINT_CHANNELS], bool) {
        // SAFETY: `active` is reader-owned and this is the reader.
        let t = unsafe { &shared.exchange.reader_slot(self.reader.active).trajectory };
        position_at(t, active, config.trajectory.blend_samples, t_ns)
    }

    fn holding_status(&self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> PluginStatus {
        if self.stale(shared, config, now_ns) {
            PluginStatus::HoldingStale
        } else {
            PluginStatus::HoldingEnd
        }
    }

    /// Holding the latched position (no trajectory since open or a reset): stale as well once
    /// no decision came for the stale timeout. A wrong root or domain, no daemon, or one that
    /// died before its first trajectory would otherwise look like a daemon waiting for context.
    fn latched_status(&self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> PluginStatus {
        if self.stale(shared, config, now_ns) {
            PluginStatus::HoldingStale
        } else {
            PluginStatus::NoTrajectory
        }
    }

    /// No decision within the stale timeout before `now_ns`, counted from the last one or from
    /// the first call since open, a reset or a clock restart, whichever is later (none yet:
    /// not stale).
    fn stale(&self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> bool {
        let Some(since) = self.waiting_since_ns else {
            return false;
        };
        let last = shared.last_decision_ns.load(Ordering::Relaxed);
        now_ns.saturating_sub(since.max(last)) > config.stale_timeout_ns
    }

    /// The plugin's time for a call whose caller read `now_ns` (see [`super::clock`]).
    fn tick_clock(&mut self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> u64 {
        let tick = self
            .clock
            .tick(now_ns, config.loop_period_ns, config.max_clock_step_ns);
        match tick.event {
            ClockEvent::Glitch => shared.bump(counter::CLOCK_GLITCHES),
            ClockEvent::Resync => {
                shared.bump(counter::CLOCK_RESYNCS);
                self.restart_on_clock_jump(shared, config, tick.jump_ns);
            }
            // Started again after a reset behind the latest command: that command's time was on
            // another clock (this one ran back while the loop was down); kept, it would refuse
            // every trajectory as late until the new time caught up.
            ClockEvent::Anchored if self.last_command_ns.is_some_and(|t| tick.t_ns < t) => {
                self.last_command_ns = None;
            }
            ClockEvent::Followed => self.watch_rate(shared, config, tick.periods),
            ClockEvent::Anchored | ClockEvent::SameTick => {}
        }
        tick.t_ns
    }

    /// Counts the periods a call skipped and tells a slow loop from lost packets. The loop runs
    /// slower than its period after [`PluginConfig::loop_rate_calls`] calls in a row that each
    /// skipped (a 500 or 100 Hz loop), or when skipping calls keep coming more often than one in
    /// `LOOP_RATE_SKIP_WEIGHT + 1` (a 600–900 Hz loop, whose calls alternate between one period
    /// and two, never several skips in a row): a leaky count, each skipping call adding
    /// [`super::LOOP_RATE_SKIP_WEIGHT`] and each call at the period taking one away, reaching
    /// [`super::LOOP_RATE_SKIP_LIMIT`]. The limit lets a 1 kHz loop's lost packets through,
    /// scattered or in bursts (twelve skipping calls more than the steady ones drain, e.g. four
    /// lost in ten cycles), since holding stops a moving arm in one tick. No command stream a
    /// slow loop receives can stay inside the limits on the robot's grid (a held command jumps
    /// at every skip), except a constant one: the latest command is held and nothing starts
    /// ([`RefusalReason::PeriodOutOfRange`] at arrival) until it has called at its period for
    /// [`super::LOOP_RATE_RECOVERY_CALLS`] calls.
    fn watch_rate(&mut self, shared: &Shared, config: &PluginConfig, periods: u64) {
        if periods > 1 {
            shared.add(counter::CYCLES_SKIPPED, periods - 1);
            self.steady_calls = 0;
            self.skipping_calls = self.skipping_calls.saturating_add(1);
            self.skip_debt = self.skip_debt.saturating_add(super::LOOP_RATE_SKIP_WEIGHT);
            let calls = config.loop_rate_calls;
            // One call after a stall longer than any lost packets a robot rides out would
            // command the trajectory that far on at once: held like a slow loop, at once.
            let stalled = periods > super::LOOP_STALL_PERIODS;
            let slow =
                self.skipping_calls >= calls || self.skip_debt >= super::LOOP_RATE_SKIP_LIMIT;
            if !self.slow_loop && calls > 0 && (slow || stalled) {
                self.slow_loop = true;
                shared.bump(counter::LOOP_RATE_FAULTS);
                self.hold_latest_command(shared, config);
            }
        } else {
            self.skipping_calls = 0;
            self.skip_debt = self.skip_debt.saturating_sub(1);
            self.steady_calls = self.steady_calls.saturating_add(1);
            if self.slow_loop && self.steady_calls >= super::LOOP_RATE_RECOVERY_CALLS {
                self.slow_loop = false;
                self.skip_debt = 0;
            }
        }
    }

    /// The caller's clock jumped and the time base restarted on it, `jump_ns` from the time the
    /// old base reached at this call. The loop kept calling once per period (the ignored readings
    /// before ran the time on), so the arm is where the active trajectory has it, moving: that
    /// trajectory continues on the new time, its activation and the latest command's time moved
    /// by the jump, one sample per tick as before, to its end at rest, and the command stays
    /// continuous (holding the latest command stopped a moving arm in one tick, far beyond the
    /// acceleration limit). The pending trajectory is dropped (counted superseded): its
    /// activation is on a clock the loop no longer reads. Where a moved time does not fit in
    /// `u64`, or nothing is active, the latest command is held and its time forgotten (kept, it
    /// would refuse every later trajectory as late after a jump back until the new time caught
    /// up).
    fn restart_on_clock_jump(&mut self, shared: &Shared, config: &PluginConfig, jump_ns: i128) {
        let moved = |t: u64| u64::try_from(i128::from(t) + jump_ns).ok();
        if self.active.is_some() {
            // SAFETY: `active` is reader-owned, this is the reader, and no reference into the
            // slot is alive.
            let slot = unsafe { shared.exchange.reader_slot_mut(self.reader.active) };
            let times = (
                moved(slot.trajectory.activation_ns),
                self.last_command_ns.and_then(moved),
            );
            if let (Some(activation_ns), Some(last_ns)) = times {
                slot.trajectory.activation_ns = activation_ns;
                self.last_command_ns = Some(last_ns);
                if self.pending_valid {
                    shared.bump(counter::SUPERSEDED);
                }
                self.pending_valid = false;
                self.waiting_since_ns = None;
                return;
            }
        }
        self.hold_latest_command(shared, config);
        self.last_command_ns = None;
        self.waiting_since_ns = None;
    }

    /// Holds the latest command (continuous: what the arm was last told) and drops the active
    /// and the pending trajectory (a pending one counts as superseded).
    fn hold_latest_command(&mut self, shared: &Shared, config: &PluginConfig) {
        if let (Some(active), Some(last)) = (self.active, self.last_command_ns) {
            let (held, _) = self.executed_at(shared, config, &active, last);
            self.hold = held;
            self.hold_valid = true;
        }
        if self.pending_valid {
            shared.bump(counter::SUPERSEDED);
        }
        self.pending_valid = false;
        self.active = None;
        shared.active_seq.store(0, Ordering::Relaxed);
        self.moving = false;
    }

    /// Activates the pending trajectory if its time has come and it may join what is commanded.
    fn activate_if_due(&mut self, shared: &Shared, config: &PluginConfig, now_ns: u64) {
        if !self.pending_valid {
            return;
        }
        // SAFETY: `pending` is reader-owned and this is the reader.
        let slot = unsafe { shared.exchange.reader_slot(self.reader.pending) };
        let (t, seq) = (&slot.trajectory, slot.decision_seq);
        if now_ns < t.activation_ns {
            return;
        }
        self.pending_valid = false;
        if past_first_interval(t, now_ns) {
            // No tick came within its first period (a stall, a restart): it would start mid-motion.
            shared.bump(counter::REFUSED);
            shared.refuse(RefusalReason::Late, seq);
            return;
        }
        let limits = &config.trajectory;
        let join = match self.join_state(shared, config, t) {
            Ok(join) => join,
            Err(reason) => {
                shared.bump(counter::REFUSED);
                shared.refuse(reason, seq);
                return;
            }
        };
        if let Err(r) = validate_join(t, &join, limits) {
            shared.bump(counter::REFUSED);
            shared.refuse(r.reason, seq);
            return;
        }
        let blend = StartBlend::new(t, &join);
        let active = Active {
            blend,
            len: executed_len(t, &blend, limits.blend_samples),
            joined: join,
        };
        std::mem::swap(&mut self.reader.active, &mut self.reader.pending);
        self.active = Some(active);
        shared.active_seq.store(seq, Ordering::Relaxed);
        shared.bump(counter::ACTIVATED);
    }

    /// What `t` joins at its activation: the executed trajectory (on its grid while it still
    /// moves) or the hold position at rest.
    fn join_state(
        &self,
        shared: &Shared,
        config: &PluginConfig,
        t: &SetpointTrajectory,
    ) -> Result<JoinState, RefusalReason> {
        let t_a = t.activation_ns;
        if let Some(active) = &self.active {
            // SAFETY: `active` is reader-owned and this is the reader.
            let old = unsafe { &shared.exchange.reader_slot(self.reader.active).trajectory };
            // Before `old`'s activation (it was activated in this tick) the history would be
            // `old`'s joined one, clamped, not what was commanded: off its grid.
            if !joins_on_grid(old, active.len, t_a, t.period_ns) {
                return Err(RefusalReason::OffGrid);
            }
            let blend = config.trajectory.blend_samples;
            let period = t.period_ns;
            let mut join = JoinState::default();
            let mut gripper = [0.0; 3];
            for (i, back) in [2 * period, period, 0].into_iter().enumerate() {
                let (p, _) = position_at(old, active, blend, t_a.saturating_sub(back));
                join.q_rad[i].copy_from_slice(&p[..ARM_JOINTS]);
                gripper[i] = p[ARM_JOINTS];
            }
            join.gripper = Some(gripper);
            // A blend still under way continues into the new trajectory's (no slope step).
            let k = t_a.saturating_sub(old.activation_ns) / old.period_ns;
            let k = k.min(active.len as u64) as usize;
            join.blend = active.blend.rates_at(k, blend);
            return Ok(join);
        }
        if self.hold_valid {
            let mut q = [0.0; ARM_JOINTS];
            q.copy_from_slice(&self.hold[..ARM_JOINTS]);
            return Ok(JoinState::holding(q, self.hold[ARM_JOINTS]));
        }
        Err(RefusalReason::NoMeasuredState)
    }

    /// The gripper the loop commands, as reported to the daemon: the latest command's, else the
    /// hold it will command, else (nothing known yet) the reported one.
    pub(crate) fn commanded_gripper(&self, reported: f64) -> f64 {
        if self.last_gripper.is_finite() {
            self.last_gripper
        } else if self.hold_valid {
            self.hold[ARM_JOINTS]
        } else {
            reported
        }
    }

    /// The joints the loop commands, as reported to the daemon [rad]: the latest command's while
    /// a trajectory defines it (executed or held at its end), else the hold it commands or will
    /// command (latched by a report), else NaN (nothing to command: [`PluginStatus::NoState`]).
    /// After a [`Self::reset`] the latest command is the old loop's, not what the new one joins.
    pub(crate) fn commanded_q(&self) -> [f64; ARM_JOINTS] {
        if self.active.is_some() {
            self.last_q
        } else if self.hold_valid {
            let mut q = [0.0; ARM_JOINTS];
            q.copy_from_slice(&self.hold[..ARM_JOINTS]);
            q
        } else {
            [f64::NAN; ARM_JOINTS]
        }
    }

    /// Forgets what the loop executes, for a loop that restarts (libfranka's `control()` after a
    /// reflex, a ros2_control re-activation): the active and the pending trajectory are dropped
    /// (a pending one counts as superseded), also one the I/O thread handed over but the loop
    /// has not taken yet, and the next report inside the joint range latches the hold again, so
    /// the first command after the restart is the measured position (the arm may have been moved
    /// by hand).
    /// Until that report the command is NaN ([`PluginStatus::NoState`]). The latest command's
    /// time is kept: a trajectory planned before the restart stays late, and one whose
    /// activation fell while the loop was down is late at the first tick (more than one period
    /// past it), never started mid-motion. Wait-free.
    pub(crate) fn reset(&mut self, shared: &Shared) {
        if self.pending_valid {
            shared.bump(counter::SUPERSEDED);
        }
        // One handed over but not taken yet was planned for the loop before the restart too.
        if shared.exchange.take(&mut self.reader) {
            shared.bump(counter::SUPERSEDED);
        }
        self.pending_valid = false;
        self.active = None;
        shared.active_seq.store(0, Ordering::Relaxed);
        self.hold_valid = false;
        self.moving = false;
        // The time base starts again at the next reading: the loop was down for an unknown time.
        self.clock.restart();
        self.waiting_since_ns = None;
        // A slow loop stays taken for one until it has called at its period again.
        self.skipping_calls = 0;
        self.skip_debt = 0;
        self.steady_calls = 0;
        // The gripper command is kept: the gripper is its own device, a reflex of the arm does
        // not move it, and re-latching its measured closedness would open a grasp (an object
        // keeps it short of its command) in one step.
    }

    /// Latches the first plausible report (since open or [`Self::reset`]) as the hold position:
    /// every joint inside its position range in `joints` (so finite) and a finite gripper. A
    /// report outside (an uninitialised array, 1e300) would become the command; the loop stays
    /// [`PluginStatus::NoState`] instead, which the published state shows.
    pub(crate) fn on_report(
        &mut self,
        joints: &JointLimits,
        q_rad: &[f64; ARM_JOINTS],
        gripper: f64,
    ) {
        let inside = (0..ARM_JOINTS)
            .all(|j| q_rad[j] >= joints.q_min_rad[j] && q_rad[j] <= joints.q_max_rad[j]);
        if !self.hold_valid && inside && gripper.is_finite() {
            self.hold[..ARM_JOINTS].copy_from_slice(q_rad);
            // After a reset the gripper keeps what was last commanded (see `reset`).
            self.hold[ARM_JOINTS] = if self.last_gripper.is_finite() {
                self.last_gripper
            } else {
                gripper.clamp(0.0, 1.0)
            };
            self.hold_valid = true;
        }
    }

    /// Status code for a report at `now_ns` (what the latest command was doing).
    pub(crate) fn status_code(&self, shared: &Shared, config: &PluginConfig, now_ns: u64) -> u32 {
        let status = if self.moving {
            PluginStatus::Tracking
        } else if self.active.is_some() {
            self.holding_status(shared, config, now_ns)
        } else if self.hold_valid {
            self.latched_status(shared, config, now_ns)
        } else {
            PluginStatus::NoState
        };
        status as u32
    }
}

/// `t` would start more than one period past its activation at `now_ns`: its first command
/// would be beyond its first sample interval, mid-motion. Exactly one period is still the
/// validated sequence (the previous tick, at the activation, commanded the join point).
fn past_first_interval(t: &SetpointTrajectory, now_ns: u64) -> bool {
    now_ns.saturating_sub(t.activation_ns) > t.period_ns
}

/// Executed position `[8]` of `active` (trajectory `t`) at `t_ns` and whether it still moves.
fn position_at(
    t: &SetpointTrajectory,
    active: &Active,
    blend_samples: u32,
    t_ns: u64,
) -> ([f64; SETPOINT_CHANNELS], bool) {
    let period = t.period_ns;
    let mut p = [0.0; SETPOINT_CHANNELS];
    let n = t.n_samples as usize;
    let gripper = |k: usize| t.positions[k.min(n - 1) * SETPOINT_CHANNELS + ARM_JOINTS];
    if t_ns < t.activation_ns {
        // Only asked for the joined history of a switch within two periods of this activation.
        let back = (t.activation_ns - t_ns).div_ceil(period).min(2) as usize;
        p[..ARM_JOINTS].copy_from_slice(&active.joined.q_rad[2 - back]);
        p[ARM_JOINTS] = active.joined.gripper.map_or(gripper(0), |g| g[2 - back]);
        return (p, true);
    }
    let elapsed = t_ns - t.activation_ns;
    let k = (elapsed / period).min(active.len as u64) as usize;
    let sample = |k: usize, j: usize| executed_position(t, &active.blend, blend_samples, k, j);
    if k + 1 < active.len {
        let frac = (elapsed % period) as f64 / period as f64;
        for j in 0..ARM_JOINTS {
            let (a, b) = (sample(k, j), sample(k + 1, j));
            p[j] = a + (b - a) * frac;
        }
        let (a, b) = (gripper(k), gripper(k + 1));
        p[ARM_JOINTS] = a + (b - a) * frac;
        (p, true)
    } else {
        for j in 0..ARM_JOINTS {
            p[j] = sample(active.len - 1, j);
        }
        p[ARM_JOINTS] = gripper(active.len - 1);
        (p, false)
    }
}
