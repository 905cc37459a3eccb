//! Panda forward kinematics of the reach world: the modified-DH chain of
//! `weaver-inference.md` §9 (7 joint rows) plus the fixed flange + hand row (d = 0.2104 m), its
//! forward-difference Jacobian, and the damped least-squares step of the base policy.

use shm_types::limits::ARM_JOINTS;
use weaver_limits::limits::JointLimits;

/// The reference start pose (doc §8.1) [rad].
pub const HOME_Q_RAD: [f64; ARM_JOINTS] = crate::sim::synth::HOME_Q_RAD;

/// Flange (0.107 m) + hand (0.1034 m) offset along the last z axis [m].
pub const HAND_OFFSET_M: f64 = 0.107 + 0.1034;

/// Forward-difference step of the Jacobian [rad].
pub const JACOBIAN_STEP_RAD: f64 = 1e-5;

/// Modified-DH rows (a [m], d [m], α [rad]) of the 7 joints.
const DH: [(f64, f64, f64); ARM_JOINTS] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];

type Mat4 = [[f64; 4]; 4];

fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// One modified-DH transform `[[cq, −sq, 0, a], [sq·cα, cq·cα, −sα, −d·sα], [sq·sα, cq·sα, cα, d·cα]]`.
fn dh(a: f64, d: f64, alpha: f64, q: f64) -> Mat4 {
    let (sq, cq) = q.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    [
        [cq, -sq, 0.0, a],
        [sq * ca, cq * ca, -sa, -d * sa],
        [sq * sa, cq * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// End-effector position ee(q) [m] in the base frame.
pub fn ee_position(q_rad: &[f64; ARM_JOINTS]) -> [f64; 3] {
    let mut t = dh(0.0, 0.0, 0.0, 0.0);
    for (j, &(a, d, alpha)) in DH.iter().enumerate() {
        t = mul(&t, &dh(a, d, alpha, q_rad[j]));
    }
    t = mul(&t, &dh(0.0, HAND_OFFSET_M, 0.0, 0.0));
    [t[0][3], t[1][3], t[2][3]]
}

/// Forward-difference Jacobian `[3][7]` of [`ee_position`] (step [`JACOBIAN_STEP_RAD`]).
pub fn jacobian(q_rad: &[f64; ARM_JOINTS]) -> [[f64; ARM_JOINTS]; 3] {
    let base = ee_position(q_rad);
    let mut jac = [[0.0; ARM_JOINTS]; 3];
    for j in 0..ARM_JOINTS {
        let mut q = *q_rad;
        q[j] += JACOBIAN_STEP_RAD;
        let moved = ee_position(&q);
        for r in 0..3 {
            jac[r][j] = (moved[r] - base[r]) / JACOBIAN_STEP_RAD;
        }
    }
    jac
}

/// Solves the 3 × 3 system `m x = b` (Cramer's rule; `m` is symmetric positive definite here).
fn solve3(m: &[[f64; 3]; 3], b: &[f64; 3]) -> [f64; 3] {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    let mut x = [0.0; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut mc = *m;
        for r in 0..3 {
            mc[r][c] = b[r];
        }
        *xc = det(&mc) / d;
    }
    x
}

/// Damping of the least-squares step.
pub const DLS_DAMPING: f64 = 1e-3;
/// Gain on the position error [1/s].
pub const DLS_GAIN: f64 = 2.0;
/// Clip of the joint command.
pub const DLS_CLIP: f64 = 0.6;

/// The base policy's joint command `v = Jᵀ (J Jᵀ + 10⁻³ I)⁻¹ (2 e)`, clipped to ±0.6, for the
/// position error `e = p_obj − ee(q)` [m].
pub fn reach_command(q_rad: &[f64; ARM_JOINTS], target_m: &[f64; 3]) -> [f64; ARM_JOINTS] {
    let ee = ee_position(q_rad);
    let jac = jacobian(q_rad);
    let mut jjt = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            jjt[r][c] = (0..ARM_JOINTS).map(|k| jac[r][k] * jac[c][k]).sum::<f64>()
                + if r == c { DLS_DAMPING } else { 0.0 };
        }
    }
    let e2 = [
        DLS_GAIN * (target_m[0] - ee[0]),
        DLS_GAIN * (target_m[1] - ee[1]),
        DLS_GAIN * (target_m[2] - ee[2]),
    ];
    let y = solve3(&jjt, &e2);
    let mut v = [0.0; ARM_JOINTS];
    for (j, vj) in v.iter_mut().enumerate() {
        *vj = (0..3)
            .map(|r| jac[r][j] * y[r])
            .sum::<f64>()
            .clamp(-DLS_CLIP, DLS_CLIP);
    }
    v
}

/// Clips joints to the Panda position limits (the hard table, no margin).
pub fn clip_to_limits(q_rad: &mut [f64; ARM_JOINTS]) {
    let l = JointLimits::franka_panda();
    for j in 0..ARM_JOINTS {
        q_rad[j] = q_rad[j].clamp(l.q_min_rad[j], l.q_max_rad[j]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ee_of_home_is_the_worked_value() {
        let ee = ee_position(&HOME_Q_RAD);
        let expected = [0.54727512, 0.03150238, 0.25778293];
        for k in 0..3 {
            assert!((ee[k] - expected[k]).abs() < 1e-7, "{ee:?}");
        }
    }

    #[test]
    fn the_reach_command_reduces_the_error_and_respects_the_clip() {
        let ee = ee_position(&HOME_Q_RAD);
        let target = [ee[0] + 0.1, ee[1] - 0.1, ee[2]];
        let v = reach_command(&HOME_Q_RAD, &target);
        assert!(v.iter().all(|x| x.abs() <= DLS_CLIP));
        let mut q = HOME_Q_RAD;
        for j in 0..ARM_JOINTS {
            q[j] += 0.05 * v[j];
        }
        let d0 = ((ee[0] - target[0]).powi(2) + (ee[1] - target[1]).powi(2)).sqrt();
        let e1 = ee_position(&q);
        let d1 = ((e1[0] - target[0]).powi(2) + (e1[1] - target[1]).powi(2)).sqrt();
        assert!(d1 < d0 - 0.005, "{d0} → {d1}");
    }

    #[test]
    fn the_jacobian_matches_a_central_difference() {
        let jac = jacobian(&HOME_Q_RAD);
        for j in 0..ARM_JOINTS {
            let (mut a, mut b) = (HOME_Q_RAD, HOME_Q_RAD);
            a[j] += 1e-4;
            b[j] -= 1e-4;
            let (pa, pb) = (ee_position(&a), ee_position(&b));
            for r in 0..3 {
                let central = (pa[r] - pb[r]) / 2e-4;
                assert!((jac[r][j] - central).abs() < 1e-4);
            }
        }
    }
}
