//! One test per `ValidationError` variant of the messages on the control loop's side of the
//! daemon — `RobotState` (from the plugin), `PlanDecision` (to it), `Status` (to monitors) —
//! with the field and index it must name (the daemon's inputs are in `validation.rs`).

use shm_types::error::ValidationError as E;
use shm_types::*;

mod messages;
use messages::*;

// ---------------------------------------------------------------- RobotState

#[test]
fn robot_non_finite() {
    let mut r = robot();
    r.q[6] = f64::NAN;
    assert_eq!(
        r.validate(),
        Err(E::NonFinite {
            field: "q",
            index: 6
        })
    );
    let mut r = robot();
    r.dq[0] = f64::INFINITY;
    assert_eq!(
        r.validate(),
        Err(E::NonFinite {
            field: "dq",
            index: 0
        })
    );
    let mut r = robot();
    r.gripper = f64::NAN;
    assert_eq!(
        r.validate(),
        Err(E::NonFinite {
            field: "gripper",
            index: 0
        })
    );
}

// The commanded joints are finite whenever the plugin commands something; NaN (nothing to
// command) only with status NoState, never ±inf.
#[test]
fn robot_commanded_q_is_finite_unless_there_is_nothing_to_command() {
    use shm_types::limits::{PLUGIN_STATUS_CODES, PLUGIN_STATUS_NO_STATE};
    for status in 0..PLUGIN_STATUS_CODES {
        let mut r = robot();
        r.plugin_status = status;
        assert_eq!(r.validate(), Ok(()), "status {status}");
        assert_eq!(
            r.commanded_joints(),
            (status != PLUGIN_STATUS_NO_STATE).then_some(&r.q)
        );
        r.commanded_q[3] = f64::NAN;
        let nan = r.validate();
        if status == PLUGIN_STATUS_NO_STATE {
            assert_eq!(nan, Ok(()));
        } else {
            assert_eq!(
                nan,
                Err(E::NonFinite {
                    field: "commanded_q",
                    index: 3
                }),
                "status {status}"
            );
        }
        for inf in [f64::INFINITY, f64::NEG_INFINITY] {
            r.commanded_q[5] = inf;
            assert_eq!(
                r.validate(),
                Err(E::NonFinite {
                    field: "commanded_q",
                    index: if status == PLUGIN_STATUS_NO_STATE {
                        5
                    } else {
                        3
                    }
                }),
                "status {status}"
            );
        }
    }
    let mut r = robot();
    r.plugin_status = PLUGIN_STATUS_NO_STATE;
    r.commanded_q = [f64::NAN; 7];
    assert_eq!(r.validate(), Ok(()));
}

// ---------------------------------------------------------------- PlanDecision

#[test]
fn decision_unknown_reason() {
    let mut d = decision();
    let unknown = shm_types::limits::REASON_COUNT as u32;
    d.reason = unknown;
    assert_eq!(
        d.validate(),
        Err(E::UnknownEnumValue {
            field: "reason",
            value: unknown
        })
    );
    for (code, reason) in DecisionReason::ALL.iter().enumerate() {
        assert_eq!(DecisionReason::from_u32(code as u32), Some(*reason));
    }
    assert_eq!(DecisionReason::from_u32(u32::MAX), None);
}

#[test]
fn decision_counts() {
    let mut d = decision();
    d.n_candidates = 0;
    d.chosen_index = 0;
    assert_eq!(
        d.validate(),
        Err(E::CountZero {
            field: "n_candidates"
        })
    );
    let mut d = decision();
    d.n_candidates = 17;
    assert_eq!(
        d.validate(),
        Err(E::CountOverCapacity {
            field: "n_candidates",
            count: 17,
            capacity: 16
        })
    );
    let mut d = decision();
    d.evaluated_candidates = 5;
    assert_eq!(
        d.validate(),
        Err(E::CountOverCapacity {
            field: "evaluated_candidates",
            count: 5,
            capacity: 4
        })
    );
}

#[test]
fn decision_chosen_index_out_of_range() {
    let mut d = decision();
    d.chosen_index = 4;
    assert_eq!(
        d.validate(),
        Err(E::OutOfRange {
            field: "chosen_index",
            index: 0
        })
    );
}

#[test]
fn decision_advantages_non_finite() {
    let mut d = decision();
    d.advantages[2] = f32::NAN;
    assert_eq!(
        d.validate(),
        Err(E::NonFinite {
            field: "advantages",
            index: 2
        })
    );
    // A fallback that imagined nothing carries no advantages to inspect.
    let mut d = decision();
    d.reason = DecisionReason::FallbackInvalidInput as u32;
    d.evaluated_candidates = 0;
    d.chosen_index = 0;
    d.advantages[0] = f32::NAN;
    assert_eq!(d.validate(), Ok(()));
}

#[test]
fn decision_trajectory_errors() {
    let mut d = decision();
    d.trajectory.n_samples = 1025;
    assert_eq!(
        d.validate(),
        Err(E::CountOverCapacity {
            field: "trajectory.n_samples",
            count: 1025,
            capacity: 1024
        })
    );
    let mut d = decision();
    d.trajectory.period_ns = 0;
    assert_eq!(
        d.validate(),
        Err(E::OutOfRange {
            field: "trajectory.period_ns",
            index: 0
        })
    );
    // Sample 10, joint 3: 10·8 + 3.
    let mut d = decision();
    d.trajectory.positions[83] = f64::NAN;
    assert_eq!(
        d.validate(),
        Err(E::NonFinite {
            field: "trajectory.positions",
            index: 83
        })
    );
    let mut d = decision();
    d.trajectory.velocities[8 * 1023 + 7] = f64::NEG_INFINITY;
    assert_eq!(
        d.validate(),
        Err(E::NonFinite {
            field: "trajectory.velocities",
            index: 8 * 1023 + 7
        })
    );
}

#[test]
fn decision_without_setpoints_is_valid() {
    let mut d = decision();
    d.trajectory.n_samples = 0;
    d.trajectory.period_ns = 0;
    d.trajectory.positions[0] = f64::NAN;
    assert_eq!(d.validate(), Ok(()));
    assert_eq!(d.trajectory.validate(), Ok(()));
}

// ---------------------------------------------------------------- Status

#[test]
fn status_unknown_state() {
    let mut s = status();
    s.state = 4;
    assert_eq!(
        s.validate(),
        Err(E::UnknownEnumValue {
            field: "state",
            value: 4
        })
    );
    assert_eq!(DaemonState::from_u32(3), Some(DaemonState::ShuttingDown));
}

#[test]
fn status_unknown_log_state() {
    let mut s = status();
    s.log_state = 4;
    assert_eq!(
        s.validate(),
        Err(E::UnknownEnumValue {
            field: "log_state",
            value: 4
        })
    );
    s.log_state = LogState::Failed as u32;
    assert_eq!(s.validate(), Ok(()));
}
