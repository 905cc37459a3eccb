//! What a trajectory joins and how the loop executes it from there: the commanded history at its
//! activation ([`JoinState`]), its start offset against that history and the blend that takes the
//! offset out ([`StartBlend`]), and the executed position at each sample ([`executed_position`]).
//! The plugin executes exactly this and the validator ([`crate::safety::validate_join`]) checks
//! exactly this; the daemon models the plugin's history with [`JoinState::continuing`].
//!
//! The blend is a quintic in the sample index that takes the offset, its slope and its curvature
//! to zero at `blend_samples`. A trajectory joining a held position or a motion without a blend in
//! progress starts it at rest (the quintic smoothstep: zero slope and curvature at both ends). One
//! activated while the trajectory it replaces is still blending out an offset starts it with that
//! blend's slope and curvature at the switch ([`BlendRates`]): the daemon plans the new trajectory
//! from its own commanded state, which does not contain the blend, so restarting the blend at rest
//! would add a velocity step of the blend's slope (9.4 mrad/s for 1 mrad 100 ms in, 9400 rad/s³ of
//! finite-difference jerk) and the valid switch would be refused.

use shm_types::limits::{ARM_JOINTS, MAX_SETPOINT_SAMPLES, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;

/// The slope [rad/sample] and curvature [rad/sample²] per joint of a start-offset blend in
/// progress at a join point; zero when none is (a held position, a trajectory past its blend).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BlendRates {
    pub slope: [f64; ARM_JOINTS],
    pub curvature: [f64; ARM_JOINTS],
}

/// The motion a trajectory joins: the commanded positions at `activation − 2·period`,
/// `activation − period` and at `activation` (the join point), joints `[7]` [rad], the commanded
/// gripper at the same instants, and the start-offset blend in progress at the join point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JoinState {
    pub q_rad: [[f64; ARM_JOINTS]; 3],
    /// Commanded gripper closedness at the same three instants [0, 1]. `None` where the caller
    /// cannot know it (the daemon joining a measured state: the plugin's commanded gripper is
    /// not on the wire); the gripper's join is then not checked. The plugin always knows it.
    pub gripper: Option<[f64; 3]>,
    /// The blend the replaced trajectory was still executing at the join point (the part of
    /// `q_rad` its own samples do not contain): the new trajectory's blend continues it.
    pub blend: BlendRates,
}

impl JoinState {
    /// Holding still at `q_rad`, the commanded gripper unknown (not checked at the join).
    pub fn at_rest(q_rad: [f64; ARM_JOINTS]) -> Self {
        Self {
            q_rad: [q_rad; 3],
            ..Self::default()
        }
    }

    /// Holding still at `q_rad` with the gripper commanded at `gripper`.
    pub fn holding(q_rad: [f64; ARM_JOINTS], gripper: f64) -> Self {
        Self {
            q_rad: [q_rad; 3],
            gripper: Some([gripper; 3]),
            ..Self::default()
        }
    }

    /// Continuing `prev` at `activation_ns`, assuming `prev` started from rest at its sample 0 (or
    /// from a state it equals there, gripper included): [`Self::continuing`] with an at-rest
    /// history before `prev`. Use [`Self::continuing`] when `prev` itself joined a moving
    /// trajectory: within two periods of `prev`'s activation the history reaches back before it.
    pub fn from_trajectory(prev: &SetpointTrajectory, activation_ns: u64) -> Self {
        let mut q0 = [0.0; ARM_JOINTS];
        q0.copy_from_slice(&prev.position(0)[..ARM_JOINTS]);
        let g0 = prev.position(0)[ARM_JOINTS];
        Self::continuing(prev, &Self::holding(q0, g0), activation_ns, 0)
    }

    /// What the loop commands around `activation_ns` while it executes `prev`, which it joined
    /// at `prev_join` (the state `prev` was validated against): the commanded positions at
    /// `activation − 2·period`, `− period` and at activation. Before `prev`'s activation these
    /// are `prev_join`'s history (an instant earlier than `prev.activation − 2·period` gets its
    /// oldest entry); from it on, `prev` as executed ([`executed_position`]: its samples with
    /// its [`StartBlend`] against `prev_join` over `blend_samples`); after its end, its last
    /// sample. The blend's rates at activation are carried. The gripper history is always known:
    /// where `prev_join`'s is not, `prev`'s sample 0 stands in. This is exactly the plugin's history
    /// when it switches from `prev` (or replaces `prev` while still pending,
    /// `activation_ns == prev.activation_ns`), so the daemon checks a chained trajectory against
    /// the motion the loop really commanded.
    pub fn continuing(
        prev: &SetpointTrajectory,
        prev_join: &JoinState,
        activation_ns: u64,
        blend_samples: u32,
    ) -> Self {
        let period = prev.period_ns.max(1);
        let blend = StartBlend::new(prev, prev_join);
        let n = (prev.n_samples as usize).max(1);
        let mut out = Self {
            blend: prev_join.blend,
            ..Self::default()
        };
        let mut gripper = [0.0; 3];
        for i in 0..3 {
            let back = (2 - i) as u64 * period;
            let g = match activation_ns.checked_sub(back) {
                Some(t) if t >= prev.activation_ns => {
                    let k = ((t - prev.activation_ns) / period) as usize;
                    let k = k.min(MAX_SETPOINT_SAMPLES + blend_samples as usize);
                    out.q_rad[i] = std::array::from_fn(|j| {
                        executed_position(prev, &blend, blend_samples, k, j)
                    });
                    if i == 2 {
                        out.blend = blend.rates_at(k, blend_samples);
                    }
                    prev.position(k.min(n - 1))[ARM_JOINTS]
                }
                _ => {
                    // Periods before prev's activation: 1 → prev_join's sample −1, 2 → −2.
                    // In u128: prev may activate within two periods of u64::MAX.
                    let before = (u128::from(prev.activation_ns) + u128::from(back))
                        .saturating_sub(u128::from(activation_ns))
                        / u128::from(period);
                    let h = 2 - before.min(2) as usize;
                    out.q_rad[i] = prev_join.q_rad[h];
                    // Unknown (prev joined a measured state): prev's own sample 0, the gripper
                    // it was planned from, as the joints assume prev started from rest there.
                    // Never left unknown: whether a chained trajectory's gripper is checked must
                    // not depend on how close to prev's activation it activates.
                    prev_join
                        .gripper
                        .map_or(prev.position(0)[ARM_JOINTS], |g| g[h])
                }
            };
            gripper[i] = g;
        }
        out.gripper = Some(gripper);
        out
    }

    /// The join point (commanded position at activation).
    pub fn position(&self) -> &[f64; ARM_JOINTS] {
        &self.q_rad[2]
    }
}

/// How a trajectory's start offset is blended out: per joint the offset [rad] at executed sample
/// 0 (`join point − sample 0`) and the slope and curvature the blend starts with (those of the
/// blend it continues; zero from rest).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StartBlend {
    pub offset_rad: [f64; ARM_JOINTS],
    pub rates: BlendRates,
}

/// Quintic Hermite basis on `x ∈ [0, 1]` with all three end conditions zero at `x = 1`: the
/// weights `[h0, h1, h2]` of the value, slope (per unit `x`) and curvature at `x = 0`, or their
/// `order`-th derivative in `x` (0, 1 or 2).
fn basis(x: f64, order: usize) -> [f64; 3] {
    let (x2, x3) = (x * x, x * x * x);
    let x4 = x2 * x2;
    let u = 1.0 - x;
    match order {
        0 => [
            // The smoothstep, written as it always was (bit-identical blends from rest).
            1.0 - x3 * (x * (6.0 * x - 15.0) + 10.0),
            x - 6.0 * x3 + 8.0 * x4 - 3.0 * x4 * x,
            0.5 * x2 * u * u * u,
        ],
        1 => [
            -30.0 * x2 * u * u,
            1.0 - 18.0 * x2 + 32.0 * x3 - 15.0 * x4,
            0.5 * (2.0 * x - 9.0 * x2 + 12.0 * x3 - 5.0 * x4),
        ],
        _ => [
            -60.0 * x * u * (1.0 - 2.0 * x),
            -36.0 * x + 96.0 * x2 - 60.0 * x3,
            1.0 - 9.0 * x + 18.0 * x2 - 10.0 * x3,
        ],
    }
}

impl StartBlend {
    /// The blend of `t` joining `join`: its offset against the join point, the join's rates.
    pub fn new(t: &SetpointTrajectory, join: &JoinState) -> Self {
        Self {
            offset_rad: join_offset(t, join),
            rates: join.blend,
        }
    }

    /// True when it changes nothing (no offset, nothing carried).
    pub fn is_none(&self) -> bool {
        let zero = |a: &[f64; ARM_JOINTS]| a.iter().all(|v| *v == 0.0);
        zero(&self.offset_rad) && zero(&self.rates.slope) && zero(&self.rates.curvature)
    }

    /// The `order`-th derivative of joint `j`'s blend at sample `k` [rad/sampleᵒʳᵈᵉʳ]; 0 from
    /// `blend_samples` on.
    fn eval(&self, k: usize, blend_samples: u32, j: usize, order: usize) -> f64 {
        let n = blend_samples as usize;
        if k >= n {
            return 0.0;
        }
        let nf = n as f64;
        let h = basis(k as f64 / nf, order);
        // The basis's variable is x = k / n: slope and curvature per sample → per unit x.
        let (d, v, a) = (
            self.offset_rad[j],
            self.rates.slope[j] * nf,
            self.rates.curvature[j] * nf * nf,
        );
        let in_x = if v == 0.0 && a == 0.0 {
            d * h[0]
        } else {
            d * h[0] + v * h[1] + a * h[2]
        };
        match order {
            0 => in_x,
            1 => in_x / nf,
            _ => in_x / (nf * nf),
        }
    }

    /// Joint `j`'s blend at sample `k` [rad].
    pub fn value(&self, k: usize, blend_samples: u32, j: usize) -> f64 {
        self.eval(k, blend_samples, j, 0)
    }

    /// The blend's slope and curvature at sample `k`: what a trajectory activated there carries.
    pub fn rates_at(&self, k: usize, blend_samples: u32) -> BlendRates {
        let mut out = BlendRates::default();
        if self.is_none() {
            return out;
        }
        for j in 0..ARM_JOINTS {
            out.slope[j] = self.eval(k, blend_samples, j, 1);
            out.curvature[j] = self.eval(k, blend_samples, j, 2);
        }
        out
    }
}

/// Samples the executed sequence moves for: the trajectory, extended to the end of the blend
/// when a blend is still under way after the last sample.
pub fn executed_len(t: &SetpointTrajectory, blend: &StartBlend, blend_samples: u32) -> usize {
    let n = t.n_samples as usize;
    if blend.is_none() {
        n
    } else {
        n.max(blend_samples as usize + 1)
    }
}

/// The plugin's grid rule ([`crate::safety::RefusalReason::OffGrid`]): whether a trajectory
/// activating at `activation_ns` with `period_ns` may switch from `old`, which the loop executes
/// for `old_len` samples ([`executed_len`]). Until three periods after `old`'s last executed
/// sample it must be on `old`'s grid (the same period, at or after `old`'s activation, a whole
/// number of periods from it): before that the history it joins (three periods back) is not yet
/// the constant hold, and a loop sampling both at one phase sees one consistent sequence only on
/// the grid. Before `old`'s activation there is no sample of it to be on. The daemon's self-check
/// runs this too, on the trajectory it expects the plugin to execute.
pub fn joins_on_grid(
    old: &SetpointTrajectory,
    old_len: usize,
    activation_ns: u64,
    period_ns: u64,
) -> bool {
    let end = old
        .activation_ns
        .saturating_add(old.period_ns.saturating_mul(old_len.max(1) as u64 - 1));
    let on_grid = period_ns == old.period_ns
        && activation_ns >= old.activation_ns
        && (activation_ns - old.activation_ns).is_multiple_of(old.period_ns);
    on_grid || activation_ns >= end.saturating_add(period_ns.saturating_mul(3))
}

/// The start offset of `t` against `join`: `join point − sample 0` per joint [rad].
pub fn join_offset(t: &SetpointTrajectory, join: &JoinState) -> [f64; ARM_JOINTS] {
    let p0 = t.position(0);
    std::array::from_fn(|j| join.position()[j] - p0[j])
}

/// Joint `j` of the commanded position at executed sample `k` ≥ 0: sample `min(k, n−1)` plus the
/// blend ([`StartBlend::value`]). The plugin executes exactly this; the validator checks exactly
/// this.
pub fn executed_position(
    t: &SetpointTrajectory,
    blend: &StartBlend,
    blend_samples: u32,
    k: usize,
    j: usize,
) -> f64 {
    let n = (t.n_samples as usize).max(1);
    let s = t.positions[k.min(n - 1) * SETPOINT_CHANNELS + j];
    let w = blend.value(k, blend_samples, j);
    if w == 0.0 {
        s
    } else {
        s + w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_basis_meets_its_end_conditions_and_its_derivatives_are_its_derivatives() {
        // At 0: h_i^(i) = 1, every other value/derivative 0; at 1 all zero.
        for order in 0..3 {
            let at0 = basis(0.0, order);
            let at1 = basis(1.0, order);
            for i in 0..3 {
                let want = if i == order { 1.0 } else { 0.0 };
                assert!(
                    (at0[i] - want).abs() < 1e-12,
                    "h{i}^({order})(0) = {}",
                    at0[i]
                );
                assert!(at1[i].abs() < 1e-12, "h{i}^({order})(1) = {}", at1[i]);
            }
        }
        // Central differences of order 0 and 1 give orders 1 and 2.
        let e = 1e-5;
        for x in [0.1, 0.37, 0.5, 0.81] {
            for order in 0..2 {
                let (lo, hi, d) = (
                    basis(x - e, order),
                    basis(x + e, order),
                    basis(x, order + 1),
                );
                for i in 0..3 {
                    let fd = (hi[i] - lo[i]) / (2.0 * e);
                    assert!(
                        (fd - d[i]).abs() < 1e-6,
                        "x {x} order {order} h{i}: {fd} vs {}",
                        d[i]
                    );
                }
            }
        }
    }

    #[test]
    fn a_blend_from_rest_is_the_smoothstep_and_a_carried_one_starts_with_its_rates() {
        let n = 200;
        let mut b = StartBlend::default();
        b.offset_rad[1] = 1e-3;
        let x: f64 = 0.3;
        let smooth = 1.0 - x * x * x * (x * (6.0 * x - 15.0) + 10.0);
        assert_eq!(b.value(60, n, 1), 1e-3 * smooth);
        assert_eq!(b.value(n as usize, n, 1), 0.0);
        // Carrying the rates at sample 60 into a new blend: same value, slope and curvature there.
        let rates = b.rates_at(60, n);
        let c = StartBlend {
            offset_rad: std::array::from_fn(|j| b.value(60, n, j)),
            rates,
        };
        assert_eq!(c.value(0, n, 1), b.value(60, n, 1));
        let slope = |s: &StartBlend, k: usize| s.value(k + 1, n, 1) - s.value(k, n, 1);
        let (old, new) = (slope(&b, 60), slope(&c, 0));
        assert!((old - new).abs() < 1e-3 * old.abs(), "{old} vs {new}");
        assert!(rates.slope[1] < 0.0 && rates.slope[0] == 0.0, "{rates:?}");
    }
}
