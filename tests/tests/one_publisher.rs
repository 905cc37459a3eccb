//! Each input stream admits one publisher process, between real processes over real iceoryx2
//! services (weaverd, the `weaver-flood` peer, the test process as policy).
//!
//! iceoryx2 0.10's subscriber always reads its lowest connection first. With two publisher ports
//! on `batches`, a peer that connected first and kept its queue full (a broken tool, a second
//! policy instance) was the only one the daemon ever read: the policy's batches were never
//! answered, never counted. Now the second process is refused its port, with a typed error naming
//! the holder; a holder killed with SIGKILL is cleaned up and the policy takes the port over; and
//! a flood started while the policy publishes is refused and cannot starve it.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use shm_types::services::{monotonic_ns, IpcSetupError, Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::CandidateBatch;
use tests::{scratch_dir, spawn_daemon, Client, Proc, Svc};
use tools::sim::synth::{fill_batch, HOME_Q_RAD};

fn batch(seq: u64, deadline_in: Duration) -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    let now = monotonic_ns();
    fill_batch(
        &mut b,
        seq,
        1,
        11,
        2,
        15,
        now + deadline_in.as_nanos() as u64,
        now,
        &HOME_Q_RAD,
        5,
    );
    b
}

fn spawn_flood(domain: &str, dir: &std::path::Path, label: &str) -> Proc {
    let args = [
        "--domain",
        domain,
        "--stream",
        "batches",
        "--seconds",
        "120",
    ]
    .map(String::from);
    Proc::spawn(
        std::path::Path::new(env!("CARGO_BIN_EXE_weaver-flood")),
        &args,
        dir,
        label,
    )
}

/// Waits (bounded: a hang becomes a failure) until `done`.
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let end = Instant::now() + Duration::from_secs(60);
    while !done() {
        assert!(Instant::now() < end, "never: {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Publishes `b` on `publisher` and returns whether its decision reached `watcher` within
/// `within` (decisions for the flood's messages are skipped).
fn answered(
    publisher: &Publisher<Svc, CandidateBatch, ()>,
    events: &iceoryx2::port::notifier::Notifier<Svc>,
    watcher: &Client,
    b: &CandidateBatch,
    within: Duration,
) -> bool {
    let mut s = publisher.loan_uninit().expect("loan");
    *CandidateBatch::zeroed_in(s.payload_mut()) = *b;
    unsafe { s.assume_init() }.send().expect("send");
    events.notify().expect("notify");
    let end = Instant::now() + within;
    while Instant::now() < end {
        if let Some(d) = watcher.next_decision(Duration::from_millis(50)) {
            if d.batch_seq == b.header.seq {
                return true;
            }
        }
    }
    false
}

#[test]
fn a_second_publisher_is_refused_so_a_flood_cannot_starve_the_policy() {
    let ipc = WeaverIpc::unique_for_test("one_publisher");
    let watcher = Client::watch(&ipc);
    let dir = scratch_dir("one_publisher");
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", &["--max-candidates", "2"]);
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );

    // A broken peer floods `batches` before the policy starts.
    let mut flood = spawn_flood(&ipc.domain, &dir, "flood1");
    wait_for("the flood runs", || flood.stdout().contains("flooding"));
    wait_for("the daemon takes the flood", || {
        watcher
            .latest_status(Duration::from_millis(100))
            .is_some_and(|s| s.batches_rejected > 0)
    });

    // The policy (its own process in a deployment; here the test process, another node).
    let policy = ipc.node::<Svc>("policy").unwrap();
    let events = ipc.notifier(&policy, Stream::Batches).unwrap();
    match ipc.publisher::<Svc, CandidateBatch>(&policy, Stream::Batches) {
        Err(IpcSetupError::PublisherTaken(taken)) => {
            assert_eq!(taken.stream, Stream::Batches);
            assert_eq!(taken.holder_pid, Some(flood.child.id() as i32), "{taken}");
            assert_eq!(
                taken.holder_node.as_deref(),
                Some("weaver-flood"),
                "{taken}"
            );
        }
        Ok(beside) => {
            // Two publishers: the policy's port came second. Whether its batch is answered while
            // the flood runs is what this branch reports.
            let served = answered(
                &beside,
                &events,
                &watcher,
                &batch(41, Duration::from_secs(2)),
                Duration::from_secs(4),
            );
            panic!(
                "a second batches publisher was admitted beside the flood; the policy's batch was \
                 answered while it ran: {served}"
            );
        }
        Err(e) => panic!("{e}"),
    }

    // The flood's process dies (SIGKILL): its port is cleaned up and the policy takes it over.
    flood.crash();
    let publisher = ipc
        .publisher::<Svc, CandidateBatch>(&policy, Stream::Batches)
        .expect("the dead flood's port is taken over");
    assert!(
        answered(
            &publisher,
            &events,
            &watcher,
            &batch(42, Duration::from_secs(30)),
            Duration::from_secs(30),
        ),
        "the policy's batch was not answered: {}",
        daemon.stderr()
    );

    // A flood started while the policy publishes is refused its port and exits; the policy is
    // answered meanwhile.
    let mut second = spawn_flood(&ipc.domain, &dir, "flood2");
    assert!(
        answered(
            &publisher,
            &events,
            &watcher,
            &batch(43, Duration::from_secs(30)),
            Duration::from_secs(30),
        ),
        "the policy's batch was not answered: {}",
        daemon.stderr()
    );
    assert_eq!(
        second.wait_timeout(Duration::from_secs(60)),
        Some(3),
        "{}",
        second.stderr()
    );
    assert!(
        second
            .stderr()
            .contains("Batches stream already has its one publisher"),
        "{}",
        second.stderr()
    );
}

/// A second weaverd on a domain another one serves is refused the decisions port and exits 1
/// (the first may stop; a supervisor's restart can then serve), naming the holder, before it has
/// opened a decision log: it used to start its logger first and leave an empty MCAP session per
/// try in its log dir, and it subscribed to the inputs of the daemon it could not replace.
#[test]
fn a_second_daemon_on_a_served_domain_fails_before_it_logs() {
    let ipc = WeaverIpc::unique_for_test("second_daemon");
    let watcher = Client::watch(&ipc);
    let dir = scratch_dir("second_daemon");
    let first_log = dir.join("first-log");
    let second_log = dir.join("second-log");
    let first = spawn_daemon(
        &ipc.domain,
        &dir,
        "weaverd-first",
        &["--log-dir", first_log.to_str().unwrap()],
    );
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        first.stderr()
    );

    let mut second = spawn_daemon(
        &ipc.domain,
        &dir,
        "weaverd-second",
        &["--log-dir", second_log.to_str().unwrap()],
    );
    let code = second.wait_timeout(Duration::from_secs(120));
    let stderr = second.stderr();
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("Decisions stream already has its one publisher")
            && stderr.contains(&first.child.id().to_string()),
        "{stderr}"
    );
    let written: Vec<_> = std::fs::read_dir(&second_log)
        .map(|entries| entries.filter_map(Result::ok).map(|e| e.path()).collect())
        .unwrap_or_default();
    assert!(written.is_empty(), "the refused daemon wrote {written:?}");
    // The first daemon still serves.
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(10)),
        "{}",
        first.stderr()
    );
}
