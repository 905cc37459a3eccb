//! The trajectory written before the last one, kept so that the next trajectory can continue it
//! instead ([`SetpointGenerator::rewind`]): the plugin refused the last one (late, under load) and
//! still executes or holds the earlier one, which the next trajectory must join exactly; planned
//! at rest from the measured state it would be refused (a moving arm, or a tracking error above
//! the plugin's 2 mrad join offset).

use shm_types::limits::{ARM_JOINTS, MAX_SETPOINT_SAMPLES, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;
use weaver_limits::safety::JoinState;

use super::SetpointGenerator;

/// The trajectory before `last`, with what it joined and its accelerations (preallocated).
pub(super) struct Previous {
    store: Box<SetpointTrajectory>,
    join: JoinState,
    acc: Vec<f64>,
    valid: bool,
}

impl Previous {
    pub(super) fn new() -> Self {
        Self {
            store: shm_types::wire::boxed_zeroed(),
            join: JoinState::default(),
            acc: vec![0.0; MAX_SETPOINT_SAMPLES * ARM_JOINTS],
            valid: false,
        }
    }

    pub(super) fn forget(&mut self) {
        self.valid = false;
    }
}

impl SetpointGenerator {
    /// Before `last` is overwritten by a new trajectory: it becomes the previous one (the
    /// buffers are swapped, nothing is copied or allocated).
    pub(super) fn keep_last_as_previous(&mut self) {
        std::mem::swap(&mut self.last_store, &mut self.prev.store);
        std::mem::swap(&mut self.last_acc, &mut self.prev.acc);
        self.prev.join = self.last_join;
        self.prev.valid = self.has_last;
    }

    /// Makes `to`, the trajectory written before the last one, the one the next trajectory
    /// continues (on its grid, from its exact commanded state). False, changing nothing, when the
    /// previous trajectory is not `to` (none kept, a reset since, or another one): the caller
    /// then has nothing exact to chain onto.
    pub fn rewind(&mut self, to: &SetpointTrajectory) -> bool {
        if !(self.prev.valid && same_trajectory(&self.prev.store, to)) {
            return false;
        }
        std::mem::swap(&mut self.last_store, &mut self.prev.store);
        std::mem::swap(&mut self.last_acc, &mut self.prev.acc);
        std::mem::swap(&mut self.last_join, &mut self.prev.join);
        self.has_last = true;
        self.prev.valid = false;
        true
    }
}

/// Same grid and the same samples, bit for bit.
fn same_trajectory(a: &SetpointTrajectory, b: &SetpointTrajectory) -> bool {
    let n = a.n_samples as usize * SETPOINT_CHANNELS;
    a.activation_ns == b.activation_ns
        && a.period_ns == b.period_ns
        && a.n_samples == b.n_samples
        && n <= a.positions.len()
        && a.positions[..n] == b.positions[..n]
        && a.velocities[..n] == b.velocities[..n]
}

#[cfg(test)]
mod tests {
    use super::super::{CommandedState, SetpointGenerator, SmoothingConfig};
    use crate::command::JointTargets;
    use shm_types::limits::ARM_JOINTS;
    use shm_types::SetpointTrajectory;

    const MS: u64 = 1_000_000;

    fn step(q0: &[f64; ARM_JOINTS], delta: f64) -> JointTargets {
        let mut t = JointTargets {
            n_targets: 2,
            ..Default::default()
        };
        for k in 0..2 {
            t.q_rad[k] = std::array::from_fn(|j| q0[j] + delta * (k + 1) as f64);
        }
        t
    }

    #[test]
    fn rewinds_only_onto_the_trajectory_written_before_the_last() {
        let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
        let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
        let mut a: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
        let mut b: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
        let t0 = 1_000 * MS;
        let start = CommandedState::at_rest(home, 0.0);
        gen.generate(&start, &step(&home, 0.1), t0, &mut a).unwrap();
        let t_b = t0 + 50 * MS;
        let s = gen.commanded_state_at(t_b).unwrap();
        gen.generate(&s, &step(&s.q_rad, -0.1), t_b, &mut b)
            .unwrap();
        let at = t0 + 80 * MS;
        let on_a = {
            let k = ((at - t0) / MS) as usize;
            a.position(k)[..ARM_JOINTS].to_vec()
        };
        assert!(!gen.rewind(&b), "the last one is not the one before it");
        assert!(gen.rewind(&a));
        let s = gen.commanded_state_at(at).unwrap();
        assert_eq!(s.q_rad.to_vec(), on_a, "continues A");
        assert!(!gen.rewind(&a), "once: nothing is kept before A");
        // A new trajectory keeps A as the one before it; a reset forgets both.
        gen.generate(&s, &step(&s.q_rad, 0.05), at, &mut b).unwrap();
        gen.reset();
        assert!(!gen.rewind(&a));
        assert!(gen.commanded_state_at(at).is_none());
    }
}
