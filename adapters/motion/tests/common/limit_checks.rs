//! Checks of emitted setpoint streams against the joint limits, and random chunks and rest
//! states for them (the smoothing limit tests).

use super::Rng;
use shm_types::limits::ARM_JOINTS;
use shm_types::SetpointTrajectory;
use weaver_limits::limits::JointLimits;
use weaver_motion::smoothing::CommandedState;

pub const DT: f64 = 1e-3;

pub fn boxed_trajectory() -> Box<SetpointTrajectory> {
    // 128 KiB: build on the heap, not the test thread's stack.
    let mut t: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    t.n_samples = 0;
    t
}

pub fn random_chunk(rng: &mut Rng, steps: usize) -> Vec<f32> {
    // Mix of smooth, saturated and sign-flipping commands; gripper around the threshold.
    let style = rng.next_u64() % 3;
    let base: Vec<f64> = (0..7).map(|_| rng.uniform(-1.5, 1.5)).collect();
    let mut out = Vec::with_capacity(steps * 8);
    for k in 0..steps {
        for j in 0..7 {
            let v = match style {
                0 => base[j],
                1 => rng.uniform(-1.2, 1.2),
                _ => {
                    if k % 2 == 0 {
                        base[j]
                    } else {
                        -base[j]
                    }
                }
            };
            out.push(v as f32);
        }
        out.push(rng.uniform(0.0, 1.0) as f32);
    }
    out
}

pub fn random_rest_state(rng: &mut Rng, lim: &JointLimits) -> CommandedState {
    let mut q = [0.0; 7];
    for j in 0..7 {
        q[j] = rng.uniform(lim.q_min_rad[j], lim.q_max_rad[j]);
    }
    CommandedState::at_rest(q, rng.uniform(0.0, 1.0))
}

/// Checks one emitted stream of positions `[n][7]` at 1 kHz (possibly spanning a switch).
pub fn check_stream(stream: &[[f64; 7]], lim: &JointLimits, what: &str) {
    check_stream_at(stream, lim, DT, what)
}

/// [`check_stream`] for samples `dt` [s] apart.
pub fn check_stream_at(stream: &[[f64; 7]], lim: &JointLimits, dt: f64, what: &str) {
    let slack = |l: f64| l * 1e-6 + 1e-9;
    for (n, p) in stream.iter().enumerate() {
        for j in 0..7 {
            assert!(
                p[j] >= lim.q_min_rad[j] - 1e-12 && p[j] <= lim.q_max_rad[j] + 1e-12,
                "{what}: sample {n} joint {j} position {} outside [{}, {}]",
                p[j],
                lim.q_min_rad[j],
                lim.q_max_rad[j]
            );
            if n >= 1 {
                let v = (p[j] - stream[n - 1][j]) / dt;
                assert!(
                    v.abs() <= lim.dq_max_rad_s[j] + slack(lim.dq_max_rad_s[j]),
                    "{what}: sample {n} joint {j} fd velocity {v}"
                );
            }
            if n >= 2 {
                let a = (p[j] - 2.0 * stream[n - 1][j] + stream[n - 2][j]) / (dt * dt);
                assert!(
                    a.abs() <= lim.ddq_max_rad_s2[j] + slack(lim.ddq_max_rad_s2[j]),
                    "{what}: sample {n} joint {j} fd acceleration {a}"
                );
            }
            if n >= 3 {
                let jerk = (p[j] - 3.0 * stream[n - 1][j] + 3.0 * stream[n - 2][j]
                    - stream[n - 3][j])
                    / (dt * dt * dt);
                assert!(
                    jerk.abs() <= lim.dddq_max_rad_s3[j] * 1.001 + 1e-3,
                    "{what}: sample {n} joint {j} fd jerk {jerk}"
                );
            }
        }
    }
}

pub fn joints(t: &SetpointTrajectory, range: std::ops::Range<usize>) -> Vec<[f64; 7]> {
    range
        .map(|k| {
            let mut p = [0.0; 7];
            p.copy_from_slice(&t.position(k)[..ARM_JOINTS]);
            p
        })
        .collect()
}

pub fn check_trajectory(t: &SetpointTrajectory, lim: &JointLimits, gripper_rate: f64, what: &str) {
    let n = t.n_samples as usize;
    assert!(n >= 1);
    for k in 0..n {
        let v = &t.velocity(k);
        for j in 0..7 {
            assert!(
                v[j].abs() <= lim.dq_max_rad_s[j] * (1.0 + 1e-9),
                "{what}: sample {k} joint {j} velocity {}",
                v[j]
            );
        }
        let g = t.position(k)[7];
        assert!((0.0..=1.0).contains(&g), "{what}: gripper {g}");
        if k > 0 {
            let dg = (g - t.position(k - 1)[7]).abs() / DT;
            assert!(
                dg <= gripper_rate * (1.0 + 1e-9),
                "{what}: gripper rate {dg}"
            );
        }
    }
    let end = t.velocity(n - 1);
    assert!(
        end[..7].iter().all(|v| *v == 0.0),
        "{what}: does not end at rest: {:?}",
        &end[..7]
    );
    // The gripper too: the plugin holds the last sample, so a gripper still moving there would
    // stop dead mid-stroke.
    assert_eq!(end[7], 0.0, "{what}: the gripper still moves at the end");
    if n >= 2 {
        assert_eq!(
            t.position(n - 1)[7],
            t.position(n - 2)[7],
            "{what}: the gripper moves into the last sample"
        );
    }
}
