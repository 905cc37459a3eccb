//! The plugin's real-time semantics through its Rust API, fed over iceoryx2 in a test domain:
//! activation at the stamp, exact samples, refused discontinuous switches, rejected invalid
//! decisions, holding at the end and when the daemon goes silent, and the published robot state.
//! The loop calls once per 1 ms tick of its own clock, faster than real time (the plugin's time
//! advances by whole periods per call: a loop jumping between instants is no loop;
//! `plugin_clock` covers interpolation between the samples and the clock's jitter).

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use adapters::exchange::{MeasuredState, StateMailbox, TrajectoryExchange};
use adapters::{Plugin, PluginConfig, PluginStats, PluginStatus};
use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, RobotState, SetpointTrajectory, WeaverIpc};
use weaver_limits::safety::RefusalReason;
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the wire types, which are plain numbers.
    unsafe { Box::new_zeroed().assume_init() }
}

fn decision(seq: u64, traj: &SetpointTrajectory) -> Box<PlanDecision> {
    let mut d: Box<PlanDecision> = zeroed();
    d.header = MessageHeader::new(MessageKind::PlanDecision, seq, monotonic_ns());
    d.n_candidates = 1;
    d.evaluated_candidates = 1;
    d.trajectory = *traj;
    d
}

const MS: u64 = 1_000_000;

/// Ticks the loop from `*t_ns` to `target_ns` (on its grid), one call per 1 ms; the last command.
fn run_to(plugin: &mut Plugin, t_ns: &mut u64, target_ns: u64) -> adapters::Setpoint {
    assert!(
        target_ns >= *t_ns && (target_ns - *t_ns).is_multiple_of(MS),
        "on the loop's grid"
    );
    while *t_ns < target_ns {
        *t_ns += MS;
        if *t_ns < target_ns {
            plugin.setpoint(*t_ns);
        }
    }
    plugin.setpoint(*t_ns)
}

/// The first instant of the loop's grid (`t_ns` + whole ms) at or after `earliest_ns`.
fn on_grid(t_ns: u64, earliest_ns: u64) -> u64 {
    t_ns + earliest_ns.saturating_sub(t_ns).div_ceil(MS) * MS
}

/// Calls `setpoint` (which takes fresh trajectories) until `done(stats)`, bounded.
fn pump(plugin: &mut Plugin, at_ns: u64, done: impl Fn(&PluginStats) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !done(&plugin.stats()) {
        assert!(Instant::now() < deadline, "timed out: {:?}", plugin.stats());
        plugin.setpoint(at_ns);
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn plugin_switches_holds_refuses_and_reports() {
    let ipc = WeaverIpc::unique_for_test("plugin_rt");
    let config = PluginConfig {
        stale_timeout_ns: 10_000_000_000,
        ..Default::default()
    };
    let mut plugin = Plugin::open_with(&ipc.domain, config).unwrap();
    let node = ipc.node::<ipc::Service>("test-daemon").unwrap();
    let publisher = ipc
        .publisher::<_, PlanDecision>(&node, Stream::Decisions)
        .unwrap();
    let notifier = ipc.notifier(&node, Stream::Decisions).unwrap();
    let states = ipc
        .subscriber::<_, RobotState>(&node, Stream::RobotState)
        .unwrap();
    let send = |d: &PlanDecision| {
        publisher.send_copy(*d).unwrap();
        notifier
            .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
            .unwrap();
    };

    let q0 = [0.2, -0.4, 0.1, -2.1, 0.0, 1.9, 0.6];
    let t0 = monotonic_ns();
    let mut t = t0;
    assert_eq!(plugin.setpoint(t0).status, PluginStatus::NoState);
    plugin.report_state(&q0, &[0.0; 7], 0.3, t0);
    let s = plugin.setpoint(t0);
    assert_eq!(
        (s.status, s.q_rad, s.gripper),
        (PluginStatus::NoTrajectory, q0, 0.3)
    );

    // The reported state is published as RobotState.
    let deadline = Instant::now() + Duration::from_secs(10);
    let published = loop {
        if let Ok(Some(sample)) = states.receive() {
            break *sample.payload();
        }
        assert!(Instant::now() < deadline, "no RobotState");
        plugin.report_state(&q0, &[0.0; 7], 0.3, monotonic_ns());
        std::thread::sleep(Duration::from_millis(2));
    };
    published.validate().unwrap();
    assert_eq!(
        (published.q, published.gripper, published.plugin_status),
        (q0, 0.3, 0)
    );

    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let mut targets = JointTargets::default();
    let chunk: Vec<f32> = (0..9)
        .flat_map(|_| [0.6f32, -0.4, 0.3, 0.5, -0.2, 0.4, -0.6, 1.0])
        .collect();
    let view = ChunkView::new(&chunk, 1, 9, 9).unwrap();
    let model = CommandModel::default();
    let start = CommandedState::at_rest(q0, 0.3);
    model.from_chunk(&view, 0, &q0, &lim, &mut targets);
    let act = on_grid(t, monotonic_ns() + 1_000_000_000);
    let mut t1: Box<SetpointTrajectory> = zeroed();
    gen.generate(&start, &targets, act, &mut t1).unwrap();
    run_to(&mut plugin, &mut t, act - MS);
    send(&decision(1, &t1));
    pump(&mut plugin, t, |s| s.trajectories_forwarded == 1);

    // Not yet due: still holding the measured position.
    assert_eq!(plugin.setpoint(t).q_rad, q0);
    // Due: it starts at its activation (a tick 10 ms past it would be late), then exact samples
    // on the grid.
    let s = run_to(&mut plugin, &mut t, act);
    assert_eq!(
        (s.status, &s.q_rad[..]),
        (PluginStatus::Tracking, &t1.position(0)[..7])
    );
    let s = run_to(&mut plugin, &mut t, act + 10 * MS);
    assert_eq!(s.status, PluginStatus::Tracking);
    assert_eq!(s.q_rad[..], t1.position(10)[..7]);
    assert_eq!(plugin.stats().trajectories_activated, 1);

    // A trajectory that does not continue the commanded motion is refused at its activation.
    let mut jump: Box<SetpointTrajectory> = zeroed();
    let mut q_jump = q0;
    q_jump[0] += 0.1;
    let none = JointTargets::default();
    gen.generate(
        &CommandedState::at_rest(q_jump, 0.3),
        &none,
        act + 300_000_000,
        &mut jump,
    )
    .unwrap();
    send(&decision(2, &jump));
    run_to(&mut plugin, &mut t, act + 200 * MS);
    pump(&mut plugin, t, |s| s.trajectories_forwarded == 2);
    let s = run_to(&mut plugin, &mut t, act + 300 * MS);
    assert_eq!(plugin.stats().switches_refused, 1);
    assert_eq!(
        s.q_rad[..],
        t1.position(300)[..7],
        "keeps following the first"
    );

    // The generator's continuation (from trajectory 1, so re-plan it first) is accepted.
    gen.generate(&start, &targets, act, &mut t1).unwrap();
    let act3 = gen.aligned_activation(act + 400_000_000);
    let s3 = gen.commanded_state_at(act3).unwrap();
    model.from_chunk(&view, 0, &s3.q_rad, &lim, &mut targets);
    let mut t3: Box<SetpointTrajectory> = zeroed();
    gen.generate(&s3, &targets, act3, &mut t3).unwrap();
    send(&decision(3, &t3));
    run_to(&mut plugin, &mut t, act + 350 * MS);
    pump(&mut plugin, t, |s| s.trajectories_forwarded == 3);
    let s = run_to(&mut plugin, &mut t, act3);
    assert_eq!(plugin.stats().trajectories_activated, 2);
    assert_eq!(s.q_rad[..], t3.position(0)[..7]);
    assert_eq!(s.q_rad[..], t1.position(400)[..7]);

    // Invalid decisions never reach the loop: a sample beyond a joint limit, a sequence regression.
    let mut bad = decision(4, &t3);
    bad.trajectory.positions[8 * 20 + 3] = 0.1;
    send(&bad);
    send(&decision(2, &t3));
    pump(&mut plugin, t, |s| s.decisions_rejected == 2);
    assert_eq!(plugin.stats().trajectories_forwarded, 3);
    let stats = plugin.stats();
    assert_eq!(stats.refused(RefusalReason::NotAtJoinState), 1, "{stats:?}");
    assert_eq!(stats.refused(RefusalReason::PositionOutsideLimits), 1);
    assert_eq!(stats.refused(RefusalReason::StaleSequence), 1);

    // The daemon is told: executing decision 3, last refused decision 2 (stale), 3 refusals.
    let deadline = Instant::now() + Duration::from_secs(10);
    let feedback = loop {
        plugin.report_state(&q0, &[0.0; 7], 0.3, monotonic_ns());
        if let Ok(Some(sample)) = states.receive() {
            let s = *sample.payload();
            if s.refusals == 3 {
                break s;
            }
        }
        assert!(Instant::now() < deadline, "no RobotState with the refusals");
        std::thread::sleep(Duration::from_millis(2));
    };
    assert_eq!(
        (
            feedback.active_decision_seq,
            feedback.last_refused_decision_seq,
            feedback.last_refusal_code
        ),
        (3, 2, RefusalReason::StaleSequence.code())
    );

    // After the end: hold the last sample; after the stale timeout: say so.
    let n3 = t3.n_samples as u64;
    let end = act3 + n3 * 1_000_000;
    let s = run_to(&mut plugin, &mut t, end);
    assert_eq!(s.status, PluginStatus::HoldingEnd);
    assert_eq!(s.q_rad[..], t3.position(n3 as usize - 1)[..7]);
    let stale = on_grid(t, monotonic_ns() + 11_000_000_000);
    let s = run_to(&mut plugin, &mut t, stale);
    assert_eq!(s.status, PluginStatus::HoldingStale);
    assert_eq!(s.q_rad[..], t3.position(n3 as usize - 1)[..7]);
    plugin.close();
}

#[test]
fn exchange_hands_over_the_newest_and_mailbox_reads_whole_states() {
    let ex = TrajectoryExchange::default();
    let mut w = ex.writer();
    let mut r = ex.reader();
    assert!(!ex.take(&mut r));
    for seq in 1..=3u64 {
        // SAFETY: single writer in this test.
        unsafe { ex.writer_slot(&w) }.decision_seq = seq;
        // The writer learns that it replaced one the reader never took (to count it).
        assert_eq!(ex.publish(&mut w), seq > 1, "seq {seq}");
    }
    assert!(ex.take(&mut r));
    // SAFETY: single reader in this test.
    assert_eq!(
        unsafe { ex.reader_slot(r.pending) }.decision_seq,
        3,
        "older ones superseded"
    );
    assert!(!ex.take(&mut r), "taken once");

    // A take undone (the loop refused what it took): the previous pending slot (3) comes back
    // and what was taken is not fresh again; not once the writer published since.
    // SAFETY (all slot accesses below): single writer and single reader in this test.
    unsafe { ex.writer_slot(&w) }.decision_seq = 4;
    assert!(!ex.publish(&mut w));
    assert!(ex.take(&mut r));
    assert!(ex.untake(&mut r));
    assert_eq!(unsafe { ex.reader_slot(r.pending) }.decision_seq, 3);
    assert!(!ex.take(&mut r), "what was undone is not fresh");
    unsafe { ex.writer_slot(&w) }.decision_seq = 5;
    assert!(!ex.publish(&mut w));
    assert!(ex.take(&mut r));
    unsafe { ex.writer_slot(&w) }.decision_seq = 6;
    assert!(!ex.publish(&mut w));
    assert!(!ex.untake(&mut r), "the writer published since");
    assert_eq!(unsafe { ex.reader_slot(r.pending) }.decision_seq, 5);
    assert!(ex.take(&mut r));
    assert_eq!(unsafe { ex.reader_slot(r.pending) }.decision_seq, 6);

    let mailbox = StateMailbox::default();
    assert_eq!(mailbox.read().unwrap().0, 0);
    let s = MeasuredState {
        q_rad: [1.0; 7],
        dq_rad_s: [2.0; 7],
        gripper: 0.5,
        commanded_gripper: 0.75,
        commanded_q: [1.5; 7],
        stamp_ns: 9,
        status: 1,
    };
    mailbox.write(&s);
    mailbox.write(&s);
    assert_eq!(mailbox.read(), Some((2, s)));
}

#[test]
fn the_plugin_opened_under_a_root_talks_only_to_peers_under_that_root() {
    use adapters::ffi::{
        weaver_plugin_close, weaver_plugin_open_at, weaver_plugin_report_state, weaver_plugin_stats,
    };
    use std::ffi::CString;
    use std::os::unix::fs::PermissionsExt;
    // A private root as weaverd prepares it ([ipc] root, mode 0700); short, since iceoryx2 puts
    // unix sockets under it.
    let root = std::env::temp_dir().join(format!("wvp{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
    let default_ipc = WeaverIpc::unique_for_test("plugin_root");
    let rooted = default_ipc.clone().with_root(&root).unwrap();
    let domain = CString::new(default_ipc.domain.clone()).unwrap();
    let root_c = CString::new(root.to_str().unwrap()).unwrap();
    // Through the C ABI, as a control loop opens it.
    let plugin = unsafe { weaver_plugin_open_at(domain.as_ptr(), root_c.as_ptr()) };
    assert!(!plugin.is_null());
    let subscribe = |ipc: &WeaverIpc, name: &str| {
        let node = ipc.node::<ipc::Service>(name).unwrap();
        let sub = ipc
            .subscriber::<_, RobotState>(&node, Stream::RobotState)
            .unwrap();
        (node, sub)
    };
    let (_n1, inside) = subscribe(&rooted, "inside");
    let (_n2, outside) = subscribe(&default_ipc, "outside");
    let q = [0.2, -0.4, 0.1, -2.1, 0.0, 1.9, 0.6];
    let deadline = Instant::now() + Duration::from_secs(10);
    let got = loop {
        unsafe {
            weaver_plugin_report_state(plugin, q.as_ptr(), [0.0; 7].as_ptr(), 0.0, monotonic_ns())
        };
        if let Ok(Some(s)) = inside.receive() {
            break *s.payload();
        }
        assert!(Instant::now() < deadline, "no RobotState under the root");
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(got.q, q);
    assert!(
        outside.receive().unwrap().is_none(),
        "a peer on the default root sees nothing"
    );
    // A decision published under the root reaches it.
    let node = rooted.node::<ipc::Service>("test-daemon").unwrap();
    let publisher = rooted
        .publisher::<_, PlanDecision>(&node, Stream::Decisions)
        .unwrap();
    let notifier = rooted.notifier(&node, Stream::Decisions).unwrap();
    let t: Box<SetpointTrajectory> = zeroed();
    publisher.send_copy(*decision(1, &t)).unwrap();
    notifier
        .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
        .unwrap();
    let mut stats = PluginStats::default();
    let deadline = Instant::now() + Duration::from_secs(10);
    while stats.decisions_received == 0 {
        assert!(
            Instant::now() < deadline,
            "decision not received: {stats:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
        unsafe { weaver_plugin_stats(plugin, &mut stats) };
    }
    unsafe { weaver_plugin_close(plugin) };
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn a_relative_root_is_refused_through_the_c_abi() {
    use adapters::ffi::{weaver_plugin_close, weaver_plugin_open_at};
    use std::ffi::CString;
    let ipc = WeaverIpc::unique_for_test("plugin_relroot");
    let domain = CString::new(ipc.domain.clone()).unwrap();
    // A relative root would resolve against whatever directory the loop was started in: a
    // different root than the daemon's, silently. NULL instead of a plugin nobody talks to.
    for relative in ["run/weaver/iceoryx2", "iceoryx2", "./iox"] {
        let root = CString::new(relative).unwrap();
        let plugin = unsafe { weaver_plugin_open_at(domain.as_ptr(), root.as_ptr()) };
        assert!(plugin.is_null(), "root {relative:?} accepted");
    }
    // A NULL root is iceoryx2's default and opens.
    let plugin = unsafe { weaver_plugin_open_at(domain.as_ptr(), std::ptr::null()) };
    assert!(!plugin.is_null());
    unsafe { weaver_plugin_close(plugin) };
}

#[test]
fn a_failed_open_says_why_through_the_c_abi() {
    use adapters::ffi::{
        weaver_plugin_abi_version, weaver_plugin_close, weaver_plugin_last_open_error,
        weaver_plugin_open, weaver_plugin_open_at, ABI_VERSION,
    };
    use std::ffi::{c_char, CString};
    let last_error = || -> (usize, String) {
        let mut buf = [0 as c_char; 256];
        let n = unsafe { weaver_plugin_last_open_error(buf.as_mut_ptr(), buf.len()) };
        let text = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
        (n, text.to_str().unwrap().to_string())
    };
    assert_eq!(weaver_plugin_abi_version(), ABI_VERSION);
    let ipc = WeaverIpc::unique_for_test("plugin_openerr");
    let domain = CString::new(ipc.domain.clone()).unwrap();
    let relative = CString::new("run/weaver/iceoryx2").unwrap();
    let plugin = unsafe { weaver_plugin_open_at(domain.as_ptr(), relative.as_ptr()) };
    assert!(plugin.is_null());
    let (n, text) = last_error();
    assert!(text.contains("run/weaver/iceoryx2"), "{text:?}");
    assert_eq!(n, text.len());
    // Truncated to the buffer, NUL-terminated, the whole length returned; NULL only measures.
    let mut small = [1 as c_char; 8];
    assert_eq!(
        unsafe { weaver_plugin_last_open_error(small.as_mut_ptr(), small.len()) },
        n
    );
    assert_eq!(small[7], 0);
    let head = unsafe { std::ffi::CStr::from_ptr(small.as_ptr()) };
    assert_eq!(head.to_str().unwrap(), &text[..7]);
    assert_eq!(
        unsafe { weaver_plugin_last_open_error(std::ptr::null_mut(), 0) },
        n
    );
    // A NULL domain, and an invalid one.
    assert!(unsafe { weaver_plugin_open(std::ptr::null()) }.is_null());
    assert!(
        last_error().1.contains("domain is NULL"),
        "{:?}",
        last_error()
    );
    let invalid = CString::new("no/slashes here").unwrap();
    assert!(unsafe { weaver_plugin_open(invalid.as_ptr()) }.is_null());
    assert!(last_error().0 > 0, "an invalid domain says why");
    // Per thread: another thread's view is its own.
    let other = std::thread::spawn(move || unsafe {
        weaver_plugin_last_open_error(std::ptr::null_mut(), 0)
    });
    assert_eq!(other.join().unwrap(), 0);
    // A successful open clears it.
    let plugin = unsafe { weaver_plugin_open(domain.as_ptr()) };
    assert!(!plugin.is_null());
    assert_eq!(last_error(), (0, String::new()));
    unsafe { weaver_plugin_close(plugin) };
}

/// A daemon restarted within the stale timeout (`systemctl restart weaverd`: its shutdown
/// answers carry no setpoints and keep the plugin's sequence fresh) numbers its decisions from 1
/// again, on a new publisher port: they start a sequence of their own. They were refused
/// `STALE_SEQUENCE` for 1.5 s after the old daemon's last, each a re-plan, while the arm held.
/// On the same port a regression is still refused.
#[test]
fn a_restarted_daemons_decisions_start_a_sequence_of_their_own() {
    let ipc = WeaverIpc::unique_for_test("plugin_restart_seq");
    let mut plugin = Plugin::open_with(&ipc.domain, PluginConfig::default()).unwrap();
    let empty: Box<SetpointTrajectory> = zeroed();
    let send_from = |node_name: &str, seqs: &[u64], plugin: &mut Plugin| {
        let node = ipc.node::<ipc::Service>(node_name).unwrap();
        let publisher = ipc
            .publisher::<_, PlanDecision>(&node, Stream::Decisions)
            .unwrap();
        let notifier = ipc.notifier(&node, Stream::Decisions).unwrap();
        for &seq in seqs {
            let before = plugin.stats().decisions_received;
            publisher.send_copy(*decision(seq, &empty)).unwrap();
            notifier
                .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
                .unwrap();
            pump(plugin, monotonic_ns(), |s| s.decisions_received > before);
        }
    };
    // The old daemon's last answers, then the new daemon's first, well within 1.5 s.
    send_from("old-daemon", &[49, 50], &mut plugin);
    send_from("new-daemon", &[1, 2, 2], &mut plugin);
    let stats = plugin.stats();
    assert_eq!(stats.decisions_received, 5, "{stats:?}");
    assert_eq!(stats.decisions_without_setpoints, 4, "{stats:?}");
    assert_eq!(
        stats.decisions_rejected, 1,
        "only the repeat on one port: {stats:?}"
    );
    assert_eq!(stats.refused(RefusalReason::StaleSequence), 1, "{stats:?}");
    assert_eq!(stats.last_refused_decision_seq, 2);
    plugin.close();
}

/// A publisher flooding the decision service faster than the I/O thread copies and validates
/// (1024-sample decisions, sends that never block) kept that thread draining for good: no
/// robot state was published, and a close never returned (its join waited on the thread).
#[test]
fn a_flood_of_decisions_neither_silences_the_robot_state_nor_blocks_a_close() {
    let ipc = WeaverIpc::unique_for_test("plugin_flood");
    let config = PluginConfig {
        state_publish_period_ns: 0,
        ..PluginConfig::default()
    };
    let mut plugin = Plugin::open_with(&ipc.domain, config).unwrap();
    let q0 = [0.2, -0.4, 0.1, -2.1, 0.0, 1.9, 0.6];
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flooder = {
        let (stop, ipc) = (stop.clone(), ipc.clone());
        std::thread::spawn(move || {
            let node = ipc.node::<ipc::Service>("flooder").unwrap();
            let publisher = ipc
                .publisher::<_, PlanDecision>(&node, Stream::Decisions)
                .unwrap();
            let notifier = ipc.notifier(&node, Stream::Decisions).unwrap();
            // A valid 1024-sample hold, so every one is validated to its end and forwarded.
            let mut long: Box<SetpointTrajectory> = zeroed();
            long.n_samples = shm_types::limits::MAX_SETPOINT_SAMPLES as u32;
            long.period_ns = MS;
            long.activation_ns = monotonic_ns() + 10 * MS;
            for k in 0..long.n_samples as usize {
                long.positions[k * 8..k * 8 + 7].copy_from_slice(&q0);
                long.positions[k * 8 + 7] = 0.3;
            }
            let mut d = decision(1, &long);
            let mut seq = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                seq += 1;
                d.header.seq = seq;
                let Ok(sample) = publisher.loan_uninit() else {
                    continue;
                };
                let _ = sample.write_payload(*d).send();
                let _ = notifier.notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY));
            }
        })
    };
    pump(&mut plugin, monotonic_ns(), |s| s.decisions_received > 100);
    let published = plugin.stats().states_published;
    let deadline = Instant::now() + Duration::from_secs(20);
    while plugin.stats().states_published < published + 5 {
        assert!(
            Instant::now() < deadline,
            "no robot state under the flood: {:?}",
            plugin.stats()
        );
        plugin.report_state(&q0, &[0.0; 7], 0.3, monotonic_ns());
        std::thread::sleep(Duration::from_millis(2));
    }
    // Closed while the flood goes on (bounded wait: a hang becomes a failure).
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        plugin.close();
        let _ = done_tx.send(());
    });
    let closed = done_rx.recv_timeout(Duration::from_secs(20));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    flooder.join().unwrap();
    assert!(closed.is_ok(), "close never returned under the flood");
}
