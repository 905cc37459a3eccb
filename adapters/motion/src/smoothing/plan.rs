//! One planning attempt of [`SetpointGenerator`]: the Ruckig segment per target (position
//! interface, retried at rest and unsynchronised, or the velocity brake), sampled onto the
//! setpoint grid through the guard. The generator's loop over attempts, its continuity and its
//! validation stay in [`super`].

use rsruckig::prelude::*;
use shm_types::limits::{ARM_JOINTS, MAX_SETPOINT_SAMPLES, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;

use super::{
    arr, guard, observer, stopping, CommandedState, SetpointGenerator, SmoothingReport, TooLong,
    Vec7,
};
use crate::command::JointTargets;

impl SetpointGenerator {
    /// One try with the first `used` targets.
    pub(super) fn attempt(
        &mut self,
        start: &CommandedState,
        targets: &JointTargets,
        used: usize,
        out: &mut SetpointTrajectory,
    ) -> Result<SmoothingReport, TooLong> {
        let cap = self.config.max_samples;
        let dt = self.config.period_ns as f64 * 1e-9;
        let step_s = self.config.control_step_ns as f64 * 1e-9;
        let mut report = SmoothingReport {
            targets_used: used,
            ..Default::default()
        };
        let mut state = (start.q_rad, start.dq_rad_s, start.ddq_rad_s2);
        let mut n = 0usize;
        let mut braked = false;
        for k in 0..used {
            let slot_end = self.slot_sample(k + 1).max(n + 1);
            let allotted = slot_end - n;
            let last = k + 1 == used;
            let target_v = if last {
                [0.0; ARM_JOINTS]
            } else {
                self.pass_velocity(start, targets, k, step_s)
            };
            let min_duration = allotted as f64 * dt;
            if self
                .plan_position(&state, &targets.q_rad[k], &target_v, min_duration, true)
                .is_err()
            {
                report.segments_replanned += 1;
                // Then at rest on time, then every joint at rest as fast as it can (no stretching).
                let zero = [0.0; ARM_JOINTS];
                if self
                    .plan_position(&state, &targets.q_rad[k], &zero, min_duration, true)
                    .is_err()
                    && self
                        .plan_position(&state, &targets.q_rad[k], &zero, 0.0, false)
                        .is_err()
                {
                    braked = true;
                    self.plan_brake(&state);
                }
            }
            let duration_samples = (self.traj.get_duration() / dt).round() as usize;
            if last || braked {
                for i in 0..duration_samples {
                    self.emit(out, n, i as f64 * dt, &mut report, cap)?;
                    n += 1;
                }
                break;
            }
            // A segment is followed to its end even when that is later than its slot: its whole
            // profile is limit-checked, while a state cut out of it (e.g. a joint stretched away
            // from its target by time synchronisation) can leave the next plan only a brake
            // through a limit. The next segment gets what is left to its own slot (catching up).
            let m = duration_samples.max(1);
            for i in 0..m {
                self.emit(out, n, i as f64 * dt, &mut report, cap)?;
                n += 1;
            }
            self.sample_at((m as f64 * dt).min(self.traj.get_duration()));
            state = (arr(&self.p), arr(&self.v), arr(&self.a));
        }
        if used == 0 {
            self.plan_brake(&state);
            let duration_samples = (self.traj.get_duration() / dt).round() as usize;
            for i in 0..duration_samples {
                self.emit(out, n, i as f64 * dt, &mut report, cap)?;
                n += 1;
            }
        }
        // The final sample is the end of the last segment, at rest by construction: write it with
        // exact zeros instead of evaluating Ruckig there.
        if n >= cap {
            return Err(TooLong);
        }
        self.sample_at(self.traj.get_duration());
        self.v = Vec7::Stack([0.0; ARM_JOINTS]);
        self.a = Vec7::Stack([0.0; ARM_JOINTS]);
        self.j = Vec7::Stack([0.0; ARM_JOINTS]);
        self.write_sample(out, n, &mut report);
        report.joints_at_rest_sample = n;
        report.braked = braked;
        n += 1;
        (n, report.gripper_at_target) = self.fill_gripper(start, targets, used, n, out);
        out.n_samples = n as u32;
        report.n_samples = n;
        Ok(report)
    }

    /// Global sample index of the 15 Hz slot boundary `k` (k = 1: first target due).
    pub(super) fn slot_sample(&self, k: usize) -> usize {
        let ns = k as u128 * self.config.control_step_ns as u128;
        ((ns + self.config.period_ns as u128 / 2) / self.config.period_ns as u128) as usize
    }

    /// See [`stopping::pass_velocity`].
    pub(super) fn pass_velocity(
        &self,
        start: &CommandedState,
        targets: &JointTargets,
        k: usize,
        step_s: f64,
    ) -> [f64; ARM_JOINTS] {
        let prev = if k == 0 {
            &start.q_rad
        } else {
            &targets.q_rad[k - 1]
        };
        stopping::pass_velocity(
            &self.planned,
            prev,
            &targets.q_rad[k],
            &targets.q_rad[k + 1],
            step_s,
        )
    }

    /// Whether every joint can still stop inside the planned limits from `(p, v, a)`; see
    /// [`stopping::can_stop`].
    pub fn can_stop(&self, p: &[f64; 7], v: &[f64; 7], a: &[f64; 7]) -> bool {
        stopping::can_stop(&self.planned, p, v, a)
    }

    pub(super) fn plan_position(
        &mut self,
        state: &([f64; 7], [f64; 7], [f64; 7]),
        target: &[f64; ARM_JOINTS],
        target_v: &[f64; ARM_JOINTS],
        min_duration: f64,
        synchronised: bool,
    ) -> Result<(), ()> {
        let input = &mut self.input;
        input.control_interface = ControlInterface::Position;
        // Unsynchronised, every joint goes straight to its target and holds there at rest: no
        // joint is stretched into an excursion by a slower one.
        input.synchronization = if synchronised {
            Synchronization::Time
        } else {
            Synchronization::None
        };
        // A discrete duration is a time synchronisation: Ruckig (the official one as well as
        // rsruckig) then stretches every joint, `None` included, to the slowest one's duration,
        // and that duration is not even discretised. Unsynchronised plans are continuous; their
        // end need not be on the grid (the at-rest end is written as the last sample).
        input.duration_discretization = if synchronised {
            DurationDiscretization::Discrete
        } else {
            DurationDiscretization::Continuous
        };
        input.current_position = Vec7::Stack(state.0);
        input.current_velocity = Vec7::Stack(state.1);
        input.current_acceleration = Vec7::Stack(state.2);
        input.target_position = Vec7::Stack(*target);
        input.target_velocity = Vec7::Stack(*target_v);
        input.target_acceleration = Vec7::Stack([0.0; ARM_JOINTS]);
        // The range includes the start: a start just outside the planned range (the daemon's
        // measured state in f32 rounds a joint held at the limit 1e-7 rad beyond it) must still
        // move back inside; the motion never goes further out than where it starts.
        let mut lim = self.planned;
        for j in 0..ARM_JOINTS {
            lim.q_min_rad[j] = lim.q_min_rad[j].min(state.0[j]);
            lim.q_max_rad[j] = lim.q_max_rad[j].max(state.0[j]);
        }
        // No position limits for Ruckig: the range is enforced on the samples below. With limits
        // set, every profile that would leave them is an rsruckig calculator error, and rsruckig
        // formats its whole input into Strings for each one before any error handler runs (a
        // chunk driving into a limit: ordinary operation, on the daemon's I/O thread, up to
        // three plans per segment). Its own check is also not enough: it checks before
        // stretching the profile to the minimum or discrete duration, and the returned profile
        // could swing past a limit (measured: 10 mrad; its `get_position_extrema` missed some).
        input.min_position = None;
        input.max_position = None;
        input.minimum_duration = Some(min_duration);
        let result = self.otg.calculate(input, &mut self.traj);
        self.observed(&result);
        match result {
            Ok(RuckigResult::Working) | Ok(RuckigResult::Finished) => {}
            _ => return Err(()),
        }
        // The samples we would emit stay inside the range (else the next, more conservative
        // plan: at rest, then unsynchronised, then the brake).
        let dt = self.otg.delta_time;
        let steps = (self.traj.get_duration() / dt).round() as usize;
        for i in 0..=steps.min(MAX_SETPOINT_SAMPLES) {
            self.sample_at(i as f64 * dt);
            let inside = (0..ARM_JOINTS).all(|j| {
                self.p[j] >= lim.q_min_rad[j] - 1e-9 && self.p[j] <= lim.q_max_rad[j] + 1e-9
            });
            if !inside {
                return Err(());
            }
        }
        Ok(())
    }

    /// Velocity-interface stop to v = a = 0. Sampled only up to its duration (it extrapolates at
    /// constant velocity after `Finished`), then held.
    pub(super) fn plan_brake(&mut self, state: &([f64; 7], [f64; 7], [f64; 7])) {
        let input = &mut self.input;
        input.control_interface = ControlInterface::Velocity;
        // Every joint stops as fast as it can: a time-synchronised brake stretches the short
        // ones, which then travel further (towards a limit).
        input.synchronization = Synchronization::None;
        // Continuous: a discrete duration would synchronise it after all (see `plan_position`).
        input.duration_discretization = DurationDiscretization::Continuous;
        input.current_position = Vec7::Stack(state.0);
        input.current_velocity = Vec7::Stack(state.1);
        input.current_acceleration = Vec7::Stack(state.2);
        input.target_velocity = Vec7::Stack([0.0; ARM_JOINTS]);
        input.target_acceleration = Vec7::Stack([0.0; ARM_JOINTS]);
        // A brake must always produce a profile; the guard checks the positions it reaches.
        input.min_position = None;
        input.max_position = None;
        input.minimum_duration = None;
        let result = self.otg.calculate(input, &mut self.traj);
        self.observed(&result);
        if result.is_err() {
            // Only with invalid limits (rejected in `new`): fall back to an empty trajectory.
            self.traj.duration = 0.0;
        }
    }

    pub(super) fn observed<E>(&mut self, result: &Result<RuckigResult, E>) {
        if let Some(observe) = self.observer.as_mut() {
            observe(&observer::PlannedSegment {
                input: &self.input,
                result: result.as_ref().ok(),
                trajectory: &self.traj,
                delta_time_s: self.otg.delta_time,
            });
        }
    }

    pub(super) fn sample_at(&mut self, t: f64) {
        let mut section = None;
        self.traj.at_time(
            t.clamp(0.0, self.traj.get_duration()),
            &mut Some(&mut self.p),
            &mut Some(&mut self.v),
            &mut Some(&mut self.a),
            &mut Some(&mut self.j),
            &mut section,
        );
    }

    pub(super) fn emit(
        &mut self,
        out: &mut SetpointTrajectory,
        n: usize,
        t: f64,
        report: &mut SmoothingReport,
        cap: usize,
    ) -> Result<(), TooLong> {
        // Keep the last slot free for the at-rest end sample.
        if n + 1 >= cap {
            return Err(TooLong);
        }
        self.sample_at(t);
        self.write_sample(out, n, report);
        Ok(())
    }

    pub(super) fn write_sample(
        &mut self,
        out: &mut SetpointTrajectory,
        n: usize,
        report: &mut SmoothingReport,
    ) {
        let mut p = arr(&self.p);
        let mut v = arr(&self.v);
        let a = arr(&self.a);
        let j = arr(&self.j);
        guard::guard_sample(&self.guarding, n, &mut p, &mut v, &a, &j, &mut report.guard);
        let base = n * SETPOINT_CHANNELS;
        out.positions[base..base + ARM_JOINTS].copy_from_slice(&p);
        out.velocities[base..base + ARM_JOINTS].copy_from_slice(&v);
        self.acc[n * ARM_JOINTS..(n + 1) * ARM_JOINTS].copy_from_slice(&a);
    }
}
