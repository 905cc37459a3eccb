//! Only the daemon may publish decisions: the decisions service built by `WeaverIpc` admits one
//! publisher port, so a second publisher — another process claiming to be the planner — is
//! refused by iceoryx2, while any number of subscribers (plugin, policy, tools) may listen. The
//! port is free again once the first publisher is gone (a restarted daemon gets it).

use iceoryx2::prelude::*;
use shm_types::services::Stream;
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
