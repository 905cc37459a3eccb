//! What the I/O thread publishes for a report whose `RobotState` would fail its own validation:
//! a bad `dq` (non-finite or beyond `MAX_MEASURED_JOINT_VELOCITY_RAD_S`; the daemon does not plan
//! from it) is published as zeros so the daemon keeps the
//! plugin's feedback, a bad gripper is refused; both are counted with the field in
//! `last_state_fault`, never dropped silently.

use std::time::{Duration, Instant};

use adapters::{Plugin, PluginConfig, PluginStats, StateFault};
use iceoryx2::prelude::*;
use shm_types::limits::MAX_MEASURED_JOINT_VELOCITY_RAD_S;
use shm_types::services::{monotonic_ns, Stream};
use shm_types::{RobotState, WeaverIpc};

const Q: [f64; 7] = [0.2, -0.4, 0.1, -2.1, 0.0, 1.9, 0.6];

/// Reports `(dq, gripper)` and ticks every 1 ms until `done(stats, newest published state)`;
/// the loop's clock is exact (`t_ns` advances by 1 ms per call), whatever the sleep took.
fn drive(
    plugin: &mut Plugin,
    t_ns: &mut u64,
    states: &iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>,
    dq: [f64; 7],
    gripper: f64,
    done: impl Fn(&PluginStats, Option<&RobotState>) -> bool,
) -> (PluginStats, Option<RobotState>) {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut newest = None;
    loop {
        *t_ns += 1_000_000;
        plugin.report_state(&Q, &dq, gripper, *t_ns);
        plugin.setpoint(*t_ns);
        while let Ok(Some(s)) = states.receive() {
            newest = Some(*s.payload());
        }
        let stats = plugin.stats();
        if done(&stats, newest.as_ref()) {
            return (stats, newest);
        }
        assert!(
            Instant::now() < deadline,
            "timed out: {stats:?}, newest state {newest:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_state_that_fails_validation_is_counted_and_a_bad_dq_still_publishes_the_feedback() {
    let ipc = WeaverIpc::unique_for_test("state-faults");
    let mut plugin = Plugin::open_with(&ipc.domain, PluginConfig::default()).unwrap();
    let node = ipc.node::<ipc::Service>("test-daemon").unwrap();
    let states = ipc
        .subscriber::<_, RobotState>(&node, Stream::RobotState)
        .unwrap();
    let mut t = monotonic_ns();

    // A velocity state that is NaN (a hardware interface before its first read): the state,
    // with the plugin's feedback, still reaches the daemon, its dq zeroed and counted.
    let (stats, got) = drive(&mut plugin, &mut t, &states, [f64::NAN; 7], 0.3, |_, s| {
        s.is_some()
    });
    let got = got.unwrap();
    got.validate().unwrap();
    assert_eq!((got.q, got.dq, got.gripper), (Q, [0.0; 7], 0.3));
    assert!(
        stats.states_dq_zeroed > 0 && stats.states_published > 0,
        "{stats:?}"
    );
    assert_eq!(stats.last_state_fault, StateFault::Velocity as u32);
    assert_eq!(stats.states_refused, 0, "{stats:?}");

    // Infinite velocity: the same.
    let before = stats.states_dq_zeroed;
    let (stats, _) = drive(
        &mut plugin,
        &mut t,
        &states,
        [f64::INFINITY; 7],
        0.3,
        |st, _| st.states_dq_zeroed > before,
    );
    assert_eq!(stats.last_state_fault, StateFault::Velocity as u32);

    // Finite but beyond shm_types' bound (deg/s passed as rad/s): the same.
    let before = stats.states_dq_zeroed;
    let beyond = [MAX_MEASURED_JOINT_VELOCITY_RAD_S * 1.01; 7];
    let (stats, got) = drive(&mut plugin, &mut t, &states, beyond, 0.3, |st, s| {
        st.states_dq_zeroed > before && s.is_some()
    });
    assert_eq!(stats.last_state_fault, StateFault::Velocity as u32);
    assert_eq!(stats.states_refused, 0, "{stats:?}");
    assert!(got
        .unwrap()
        .dq
        .iter()
        .all(|v| v.abs() <= MAX_MEASURED_JOINT_VELOCITY_RAD_S));

    // Good reports publish as they are.
    let dq = [0.01; 7];
    let (_, got) = drive(&mut plugin, &mut t, &states, dq, 0.3, |_, s| {
        s.is_some_and(|s| s.dq == dq)
    });
    assert_eq!(got.unwrap().gripper, 0.3);

    // The gripper turns NaN after the hold latched (a gripper thread failing to read): the
    // measurement cannot be published, but it is counted, with the field.
    let (stats, _) = drive(&mut plugin, &mut t, &states, dq, f64::NAN, |st, _| {
        st.states_refused >= 3
    });
    assert_eq!(stats.last_state_fault, StateFault::Gripper as u32);
    let published = stats.states_published;
    let (stats, _) = drive(&mut plugin, &mut t, &states, dq, f64::NAN, |st, _| {
        st.states_refused >= 6
    });
    assert_eq!(
        stats.states_published, published,
        "a NaN gripper is never published"
    );
    plugin.close();
}

#[test]
fn the_fault_codes_are_stable() {
    for (i, f) in StateFault::ALL.into_iter().enumerate() {
        assert_eq!(f as u32, i as u32);
        assert_eq!(StateFault::from_code(i as u32), Some(f));
    }
    assert_eq!(StateFault::from_code(StateFault::ALL.len() as u32), None);
}
