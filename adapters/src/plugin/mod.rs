//! Control-loop plugin: what a 1 kHz joint-position loop (libfranka, ros2_control) links to.
//!
//! [`Plugin::open`] starts a background I/O thread that owns the iceoryx2 ports (they are `!Send`):
//! it receives [`shm_types::PlanDecision`]s, validates each one completely (message checks,
//! sequence, every sample inside the joint limits, not already expired) and hands the trajectory
//! over through a preallocated lock-free [`exchange::TrajectoryExchange`]; it publishes the
//! measured state the loop reports as [`shm_types::RobotState`]. The loop side,
//! [`Plugin::setpoint`] and [`Plugin::report_state`], is wait-free and allocation-free: a few
//! atomic loads/swaps and arithmetic, never a lock, syscall or I/O.
//!
//! Semantics of [`Plugin::setpoint`]: a trajectory becomes active at its `activation_ns` (switches
//! are checked for continuity with what was last commanded); between samples positions are
//! interpolated linearly; after the last sample the last position is held ([`PluginStatus::HoldingEnd`],
//! or [`PluginStatus::HoldingStale`] when no decision arrived within
//! [`PluginConfig::stale_timeout_ns`]). Trajectories always end at rest, so a daemon that dies
//! mid-motion leaves the arm finishing its last trajectory and then holding — never an abrupt stop.

pub mod exchange;
pub mod ffi;
mod io;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use shm_types::limits::{ARM_JOINTS, SETPOINT_CHANNELS};

use crate::limits::JointLimits;
use exchange::{ExchangeReader, MeasuredState, StateMailbox, TrajectoryExchange};

/// What the plugin is doing; also the `plugin_status` of the published `RobotState`.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PluginStatus {
    /// No trajectory yet: holding the first reported position (or zeros before any report).
    NoTrajectory = 0,
    /// Following a trajectory.
    Tracking = 1,
    /// The trajectory ran out; holding its last position; the daemon is alive.
    HoldingEnd = 2,
    /// Holding, and no decision arrived within the stale timeout (daemon gone or stalled).
    HoldingStale = 3,
}

/// Configuration of the plugin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PluginConfig {
    /// Limits every received sample must satisfy (decisions outside are rejected whole).
    pub limits: JointLimits,
    /// No decision for this long [ns] → holding is reported as stale.
    pub stale_timeout_ns: u64,
    /// `RobotState` publication period [ns] (the loop may report faster; the latest is sent).
    pub state_publish_period_ns: u64,
    /// Largest position jump accepted at a switch while moving [rad] (our generator starts new
    /// trajectories exactly at the previous commanded state, so this is round-off only).
    pub max_switch_jump_rad: f64,
    /// Largest velocity jump accepted at a switch [rad/s].
    pub max_switch_velocity_jump_rad_s: f64,
    /// Largest position jump accepted for a trajectory that starts while the plugin holds still
    /// (e.g. planned from the measured position by a restarted daemon) [rad].
    pub max_rest_start_jump_rad: f64,
}

impl Default for PluginConfig {
    fn default() -> Self {
        Self {
            limits: JointLimits::franka_panda(),
            stale_timeout_ns: 1_500_000_000,
            state_publish_period_ns: 10_000_000,
            max_switch_jump_rad: 1e-6,
            max_switch_velocity_jump_rad_s: 1e-4,
            max_rest_start_jump_rad: 2e-3,
        }
    }
}

/// Counters since open (read with [`Plugin::stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct PluginStats {
    /// Decisions received from iceoryx2.
    pub decisions_received: u64,
    /// Decisions rejected by validation on the I/O thread.
    pub decisions_rejected: u64,
    /// Trajectories handed to the loop.
    pub trajectories_forwarded: u64,
    /// Trajectories that became active.
    pub trajectories_activated: u64,
    /// Trajectories refused at their activation (discontinuous with the commanded state).
    pub switches_refused: u64,
    /// Pending trajectories replaced by a newer one before activation.
    pub trajectories_superseded: u64,
    /// `RobotState` messages published.
    pub states_published: u64,
}

/// Why [`Plugin::open`] failed.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    #[error("iceoryx2 setup: {0}")]
    Ipc(String),
    #[error("plugin I/O thread could not start: {0}")]
    Thread(String),
}

/// State shared by the RT side and the I/O thread: atomics and preallocated buffers only.
pub(crate) struct Shared {
    pub exchange: TrajectoryExchange,
    pub state: StateMailbox,
    pub stop: AtomicBool,
    pub last_decision_ns: AtomicU64,
    pub counters: [AtomicU64; 7],
}

pub(crate) mod counter {
    pub const RECEIVED: usize = 0;
    pub const REJECTED: usize = 1;
    pub const FORWARDED: usize = 2;
    pub const ACTIVATED: usize = 3;
    pub const REFUSED: usize = 4;
    pub const SUPERSEDED: usize = 5;
    pub const PUBLISHED: usize = 6;
}

impl Shared {
    pub(crate) fn bump(&self, which: usize) {
        self.counters[which].fetch_add(1, Ordering::Relaxed);
    }
}

/// One setpoint for the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Joint position command `[7]` [rad].
    pub q_rad: [f64; ARM_JOINTS],
    /// Gripper closedness command [0, 1].
    pub gripper: f64,
    pub status: PluginStatus,
}

/// RT-side state, touched only by the thread calling [`Plugin::setpoint`].
struct RtState {
    reader: ExchangeReader,
    active_valid: bool,
    pending_valid: bool,
    /// The active trajectory was started from `hold` (commanded by a trajectory or latched).
    hold: [f64; SETPOINT_CHANNELS],
    hold_valid: bool,
    hold_commanded: bool,
    last_out: [f64; SETPOINT_CHANNELS],
    last_vel: [f64; ARM_JOINTS],
}

/// The plugin. `setpoint` takes `&mut self`: one RT thread drives it.
pub struct Plugin {
    shared: Arc<Shared>,
    config: PluginConfig,
    rt: RtState,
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
        let ipc = shm_types::WeaverIpc::new(domain).map_err(|e| PluginError::Ipc(e.to_string()))?;
        let shared = Arc::new(Shared {
            exchange: TrajectoryExchange::default(),
            state: StateMailbox::default(),
            stop: AtomicBool::new(false),
            last_decision_ns: AtomicU64::new(0),
            counters: std::array::from_fn(|_| AtomicU64::new(0)),
        });
        let reader = shared.exchange.reader();
        let io = io::spawn(ipc, config, Arc::clone(&shared))?;
        Ok(Self {
            shared,
            config,
            rt: RtState {
                reader,
                active_valid: false,
                pending_valid: false,
                hold: [0.0; SETPOINT_CHANNELS],
                hold_valid: false,
                hold_commanded: false,
                last_out: [0.0; SETPOINT_CHANNELS],
                last_vel: [0.0; ARM_JOINTS],
            },
            io: Some(io),
        })
    }

    /// The command for `now_ns` (CLOCK_MONOTONIC). Wait-free, allocation-free, no I/O.
    pub fn setpoint(&mut self, now_ns: u64) -> Setpoint {
        // A due pending trajectory is activated before a newer one may replace it.
        self.activate_if_due(now_ns);
        if self.shared.exchange.take(&mut self.rt.reader) {
            if self.rt.pending_valid {
                self.shared.bump(counter::SUPERSEDED);
            }
            self.rt.pending_valid = true;
            self.activate_if_due(now_ns);
        }
        let status = if self.rt.active_valid {
            let (p, v, running) = self.active_state_at(now_ns);
            self.rt.last_out = p;
            self.rt.last_vel = v;
            if running {
                PluginStatus::Tracking
            } else {
                self.rt.hold = p;
                self.rt.hold_valid = true;
                self.rt.hold_commanded = true;
                self.holding_status(now_ns)
            }
        } else if self.rt.hold_valid {
            self.rt.last_out = self.rt.hold;
            if self.rt.hold_commanded {
                self.holding_status(now_ns)
            } else {
                PluginStatus::NoTrajectory
            }
        } else {
            PluginStatus::NoTrajectory
        };
        let mut q_rad = [0.0; ARM_JOINTS];
        q_rad.copy_from_slice(&self.rt.last_out[..ARM_JOINTS]);
        Setpoint {
            q_rad,
            gripper: self.rt.last_out[ARM_JOINTS],
            status,
        }
    }

    /// The active trajectory at `t_ns`: positions `[8]` and joint velocities `[7]`, linearly
    /// interpolated between samples; the last sample (at rest) after the end. `running` is false
    /// once the last sample is reached.
    fn active_state_at(&self, t_ns: u64) -> ([f64; SETPOINT_CHANNELS], [f64; ARM_JOINTS], bool) {
        // SAFETY: `active` is owned by the reader, and only the reader (&self of the RT side) calls.
        let slot = unsafe { self.shared.exchange.reader_slot(self.rt.reader.active) };
        let t = &slot.trajectory;
        let n = t.n_samples as usize;
        let elapsed = t_ns.saturating_sub(t.activation_ns);
        let k = (elapsed / t.period_ns).min(n as u64) as usize;
        let mut p = [0.0; SETPOINT_CHANNELS];
        let mut v = [0.0; ARM_JOINTS];
        if k + 1 < n {
            let frac = (elapsed % t.period_ns) as f64 / t.period_ns as f64;
            let (a, b) = (t.position(k), t.position(k + 1));
            for c in 0..SETPOINT_CHANNELS {
                p[c] = a[c] + (b[c] - a[c]) * frac;
            }
            let (va, vb) = (t.velocity(k), t.velocity(k + 1));
            for j in 0..ARM_JOINTS {
                v[j] = va[j] + (vb[j] - va[j]) * frac;
            }
            (p, v, true)
        } else {
            p.copy_from_slice(t.position(n - 1));
            (p, v, false)
        }
    }

    fn holding_status(&self, now_ns: u64) -> PluginStatus {
        let last = self.shared.last_decision_ns.load(Ordering::Relaxed);
        if now_ns.saturating_sub(last) > self.config.stale_timeout_ns {
            PluginStatus::HoldingStale
        } else {
            PluginStatus::HoldingEnd
        }
    }

    /// Activates the pending trajectory if its time has come and it continues what is commanded.
    fn activate_if_due(&mut self, now_ns: u64) {
        if !self.rt.pending_valid {
            return;
        }
        // SAFETY: `pending` is reader-owned and we are the reader.
        let slot = unsafe { self.shared.exchange.reader_slot(self.rt.reader.pending) };
        let t = &slot.trajectory;
        if now_ns < t.activation_ns {
            return;
        }
        self.rt.pending_valid = false;
        if !self.continues(t) {
            self.shared.bump(counter::REFUSED);
            return;
        }
        std::mem::swap(&mut self.rt.reader.active, &mut self.rt.reader.pending);
        self.rt.active_valid = true;
        self.shared.bump(counter::ACTIVATED);
    }

    /// Sample 0 of `t` must continue what is commanded at its activation. While the active
    /// trajectory is still moving then, exactly (up to round-off: the daemon plans from that very
    /// state). While holding at rest, a start at rest within the rest tolerance is accepted too (a
    /// restarted daemon plans from the measured position, which differs by the tracking error).
    fn continues(&self, t: &shm_types::SetpointTrajectory) -> bool {
        let (p0, v0) = (t.position(0), t.velocity(0));
        let cfg = &self.config;
        let (p_ref, v_ref, pos_tol) = if self.rt.active_valid {
            match self.active_state_at(t.activation_ns) {
                (p, v, true) => (p, v, cfg.max_switch_jump_rad),
                (p, v, false) => (p, v, cfg.max_rest_start_jump_rad),
            }
        } else if self.rt.hold_valid {
            (self.rt.hold, [0.0; ARM_JOINTS], cfg.max_rest_start_jump_rad)
        } else {
            // Nothing commanded and nothing measured: no reference to check a start against.
            return false;
        };
        (0..ARM_JOINTS).all(|j| {
            (p0[j] - p_ref[j]).abs() <= pos_tol
                && (v0[j] - v_ref[j]).abs() <= cfg.max_switch_velocity_jump_rad_s
        })
    }

    /// Reports the measured state. Wait-free; the I/O thread publishes the latest one. The first
    /// report before any trajectory latches the hold position.
    pub fn report_state(
        &mut self,
        q_rad: &[f64; ARM_JOINTS],
        dq_rad_s: &[f64; ARM_JOINTS],
        gripper: f64,
        now_ns: u64,
    ) {
        if !self.rt.hold_valid && q_rad.iter().all(|v| v.is_finite()) && gripper.is_finite() {
            self.rt.hold[..ARM_JOINTS].copy_from_slice(q_rad);
            self.rt.hold[ARM_JOINTS] = gripper.clamp(0.0, 1.0);
            self.rt.hold_valid = true;
            self.rt.last_out = self.rt.hold;
        }
        let status = self.current_status_code(now_ns);
        self.shared.state.write(&MeasuredState {
            q_rad: *q_rad,
            dq_rad_s: *dq_rad_s,
            gripper,
            stamp_ns: now_ns,
            status,
        });
    }

    fn current_status_code(&self, now_ns: u64) -> u32 {
        if self.rt.active_valid || self.rt.hold_commanded {
            if self.rt.last_vel.iter().any(|v| *v != 0.0) {
                PluginStatus::Tracking as u32
            } else {
                self.holding_status(now_ns) as u32
            }
        } else {
            PluginStatus::NoTrajectory as u32
        }
    }

    /// Counters since open.
    pub fn stats(&self) -> PluginStats {
        let c = |i: usize| self.shared.counters[i].load(Ordering::Relaxed);
        PluginStats {
            decisions_received: c(counter::RECEIVED),
            decisions_rejected: c(counter::REJECTED),
            trajectories_forwarded: c(counter::FORWARDED),
            trajectories_activated: c(counter::ACTIVATED),
            switches_refused: c(counter::REFUSED),
            trajectories_superseded: c(counter::SUPERSEDED),
            states_published: c(counter::PUBLISHED),
        }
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
