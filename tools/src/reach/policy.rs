//! The base policy of the reach world: B noisy variants of a damped least-squares reach command
//! (reach-world README, *Base policy*); the base policy executes candidate 0.

use shm_types::limits::{ACTION_DIM, ARM_JOINTS};

use super::kinematics::reach_command;
use super::rng::Rng;

/// Control steps per chunk.
pub const CHUNK_STEPS: usize = 15;
/// Per-joint bias standard deviation.
pub const BIAS_STD: f64 = 0.5;
/// Random-walk scale: w_k = 0.1 · Σ_{i ≤ k} n_i / 4.
pub const WALK_SCALE: f64 = 0.1 / 4.0;

/// Writes `b` candidate chunks `[b][15][8]` (7 joint commands in [−1, 1], gripper 0) into `out`,
/// which has `step_stride` steps per candidate (≥ 15).
pub fn candidates(
    q_rad: &[f64; ARM_JOINTS],
    object_m: &[f64; 3],
    b: usize,
    rng: &mut Rng,
    step_stride: usize,
    out: &mut [f32],
) {
    let v = reach_command(q_rad, object_m);
    for c in 0..b {
        let mut bias = [0.0; ARM_JOINTS];
        for x in bias.iter_mut() {
            *x = BIAS_STD * rng.normal();
        }
        let mut walk = [0.0; ARM_JOINTS];
        for k in 0..CHUNK_STEPS {
            let row = &mut out[(c * step_stride + k) * ACTION_DIM..][..ACTION_DIM];
            for j in 0..ARM_JOINTS {
                walk[j] += rng.normal();
                row[j] = (v[j] + bias[j] + WALK_SCALE * walk[j]).clamp(-1.0, 1.0) as f32;
            }
            row[ARM_JOINTS] = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::kinematics::{ee_position, HOME_Q_RAD};
    use super::*;

    #[test]
    fn candidates_are_clipped_noisy_variants_of_one_command() {
        let ee = ee_position(&HOME_Q_RAD);
        let target = [ee[0] + 0.1, ee[1], ee[2] - 0.1];
        let mut out = vec![9.0f32; 4 * CHUNK_STEPS * ACTION_DIM];
        candidates(
            &HOME_Q_RAD,
            &target,
            4,
            &mut Rng::new(5),
            CHUNK_STEPS,
            &mut out,
        );
        assert!(out.iter().all(|x| x.abs() <= 1.0));
        let v = reach_command(&HOME_Q_RAD, &target);
        // Averaged over candidates and steps, the commands scatter around v (bias σ 0.5).
        let mut spread = 0.0;
        for c in 0..4 {
            let a = &out[c * CHUNK_STEPS * ACTION_DIM..][..ACTION_DIM];
            let b = &out[(c * CHUNK_STEPS + 1) * ACTION_DIM..][..ACTION_DIM];
            assert_eq!(a[ARM_JOINTS], 0.0);
            for j in 0..ARM_JOINTS {
                // Consecutive steps differ only by one walk increment (σ 0.025), unless clipped.
                if a[j].abs() < 1.0 && b[j].abs() < 1.0 {
                    assert!((a[j] - b[j]).abs() < 0.2);
                }
                spread += (a[j] as f64 - v[j]).abs();
            }
        }
        assert!(spread > 0.5, "candidates should differ from the command");
        assert_ne!(out[0], out[CHUNK_STEPS * ACTION_DIM]);
    }
}
