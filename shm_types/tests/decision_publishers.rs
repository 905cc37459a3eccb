//! Only the daemon may publish decisions: the decisions service built by `WeaverIpc` admits one
//! publisher port, so a second publisher — another process claiming to be the planner — is
//! refused by iceoryx2, while any number of subscribers (plugin, policy, tools) may listen. The
//! port is free again once the first publisher is gone (a restarted daemon gets it). Every other
//! stream admits one publisher too.

use iceoryx2::prelude::*;
use shm_types::services::{IpcSetupError, Stream};
use shm_types::{PlanDecision, WeaverIpc};

#[test]
fn a_second_decisions_publisher_is_refused() {
    assert_eq!(Stream::Decisions.qos().max_publishers, 1);
    let ipc = WeaverIpc::unique_for_test("decision_publishers");
    let daemon = ipc.node::<ipc::Service>("daemon").unwrap();
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let first = ipc
        .data_service::<_, PlanDecision>(&daemon, Stream::Decisions)
        .unwrap()
        .publisher_builder()
        .create()
        .expect("the daemon's publisher");

    // Another node (as another process would) opens the same service and tries to publish.
    let service = ipc
        .data_service::<_, PlanDecision>(&intruder, Stream::Decisions)
        .unwrap();
    let second = service.publisher_builder().create();
    let err = second.expect_err("a second decisions publisher must be refused");
    assert!(
        format!("{err:?}").contains("ExceedsMaxSupportedPublishers"),
        "{err:?}"
    );
    // Listening is allowed.
    let _subscriber = service.subscriber_builder().create().unwrap();

    // Once the first publisher is gone, a (restarted) daemon can publish again.
    drop(first);
    let _again = service
        .publisher_builder()
        .create()
        .expect("port free again");
    let third = ipc
        .data_service::<_, PlanDecision>(&daemon, Stream::Decisions)
        .unwrap()
        .publisher_builder()
        .create();
    assert!(third.is_err(), "still only one at a time");
}

// Every stream admits one publisher process: iceoryx2 0.10's subscriber reads its lowest
// connection first, so a second publisher that kept its queue full starved the first. The second
// is refused with a typed error naming the holder, and the port is free again once it is gone.
#[test]
fn every_stream_admits_one_publisher_and_a_second_is_told_who_holds_it() {
    for stream in Stream::ALL {
        assert_eq!(stream.qos().max_publishers, 1, "{stream:?}");
    }
    let ipc = WeaverIpc::unique_for_test("one_publisher");
    let policy = ipc.node::<ipc::Service>("policy").unwrap();
    let tool = ipc.node::<ipc::Service>("tool").unwrap();
    let first = ipc
        .publisher::<_, shm_types::CandidateBatch>(&policy, Stream::Batches)
        .expect("the policy's publisher");
    let err = ipc
        .publisher::<_, shm_types::CandidateBatch>(&tool, Stream::Batches)
        .expect_err("a second batches publisher must be refused");
    let IpcSetupError::PublisherTaken(taken) = &err else {
        panic!("{err}");
    };
    assert_eq!(taken.stream, Stream::Batches);
    assert_eq!(taken.holder_pid, Some(std::process::id() as i32));
    assert_eq!(taken.holder_node.as_deref(), Some("policy"));
    assert!(
        err.to_string()
            .contains("Batches stream already has its one publisher (pid "),
        "{err}"
    );
    // Subscribing is not limited.
    ipc.subscriber::<_, shm_types::CandidateBatch>(&tool, Stream::Batches)
        .expect("a subscriber");
    drop(first);
    ipc.publisher::<_, shm_types::CandidateBatch>(&tool, Stream::Batches)
        .expect("the port is free again");
}

/// A service created first by a peer with the stream's QoS except `edit` (iceoryx2 would open it
/// for anyone requesting no more than it offers).
fn precreate<T: core::fmt::Debug + ZeroCopySend>(
    ipc: &WeaverIpc,
    node: &Node<ipc::Service>,
    stream: Stream,
    edit: impl FnOnce(&mut shm_types::services::StreamQos),
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()> {
    let mut qos = stream.qos();
    edit(&mut qos);
    node.service_builder(&ServiceName::new(&ipc.names.data(stream)).unwrap())
        .publish_subscribe::<T>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(1)
        .history_size(qos.history)
        .enable_safe_overflow(true)
        .create()
        .unwrap()
}

// Whoever created a service first set its real QoS, unchecked: `max_publishers(2)` on
// decisions admitted a second "planner", `history_size(16)` on batches handed a restarted
// daemon old batches to execute. Both are refused, naming the stream, field and values.
#[test]
fn a_service_precreated_with_other_qos_is_refused() {
    let ipc = WeaverIpc::unique_for_test("precreated_qos");
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let daemon = ipc.node::<ipc::Service>("daemon").unwrap();

    let _decisions =
        precreate::<PlanDecision>(&ipc, &intruder, Stream::Decisions, |q| q.max_publishers = 2);
    let err = ipc
        .publisher::<_, PlanDecision>(&daemon, Stream::Decisions)
        .expect_err("a decisions service admitting two publishers must be refused")
        .to_string();
    assert!(
        err.contains("Decisions") && err.contains("max_publishers = 2, expected exactly 1"),
        "{err}"
    );

    let _batches = precreate::<shm_types::CandidateBatch>(&ipc, &intruder, Stream::Batches, |q| {
        q.history = 16
    });
    let err = ipc
        .subscriber::<_, shm_types::CandidateBatch>(&daemon, Stream::Batches)
        .expect_err("a batches service with a history must be refused")
        .to_string();
    assert!(
        err.contains("Batches") && err.contains("history_size = 16, expected exactly 0"),
        "{err}"
    );

    // A service created with exactly the stream's QoS is opened as before.
    let _frames = precreate::<shm_types::LatentFrame>(&ipc, &intruder, Stream::Frames, |_| {});
    ipc.subscriber::<_, shm_types::LatentFrame>(&daemon, Stream::Frames)
        .expect("same QoS");
}

#[test]
fn the_qos_check_names_the_field_and_both_values() {
    let m = shm_types::services::QosMismatch {
        stream: Some(Stream::Batches),
        field: "subscriber_max_buffer_size",
        expected: 16,
        found: 4,
    };
    assert!(
        m.to_string()
            .contains("subscriber_max_buffer_size = 4, expected at least 16"),
        "{m}"
    );
}

// The event services were opened unchecked: iceoryx2 verifies only what the builder set, so a
// peer that created a stream's wake-up service first with a deadline (every notify then fails
// with MissedDeadline after that much silence) or with notifier created/dropped events (spurious
// wake-ups) set them silently for everyone. Both are refused, naming the stream and the field.
#[test]
fn an_event_service_precreated_with_other_settings_is_refused() {
    use core::time::Duration;
    use shm_types::ipc_checks::{QosMismatch, QOS_NONE};
    let ipc = WeaverIpc::unique_for_test("precreated_events");
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let daemon = ipc.node::<ipc::Service>("daemon").unwrap();
    let builder = |stream| {
        intruder
            .service_builder(&ServiceName::new(&ipc.names.event(stream)).unwrap())
            .event()
            .max_notifiers(4)
            .max_listeners(4)
            .max_nodes(10)
            .notifier_dead_event(EventId::new(shm_types::services::EVENT_NOTIFIER_DEAD))
    };
    let _frames = builder(Stream::Frames)
        .deadline(Duration::from_millis(5))
        .create()
        .unwrap();
    let err = ipc
        .listener(&daemon, Stream::Frames)
        .expect_err("an event service with a deadline must be refused");
    assert_eq!(
        err,
        IpcSetupError::Qos {
            service: ipc.names.event(Stream::Frames),
            mismatch: QosMismatch {
                stream: Some(Stream::Frames),
                field: "deadline_ns",
                expected: QOS_NONE,
                found: 5_000_000,
            }
        }
    );
    assert!(
        err.to_string()
            .contains("deadline_ns = 5000000, expected exactly none"),
        "{err}"
    );

    let _batches = builder(Stream::Batches)
        .notifier_created_event(EventId::new(7))
        .create()
        .unwrap();
    let err = ipc
        .notifier(&daemon, Stream::Batches)
        .expect_err("an event service emitting notifier-created events must be refused");
    assert!(
        err.to_string()
            .contains("notifier_created_event = 7, expected exactly none"),
        "{err}"
    );

    // The stream's own settings open as before.
    let _task = builder(Stream::Task).create().unwrap();
    ipc.listener(&daemon, Stream::Task).expect("same settings");
}
