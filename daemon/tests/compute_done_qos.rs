//! The daemon's internal wake-up (`compute_done`: the compute thread waking the I/O thread) lives
//! in the domain's namespace like the streams' services, so a peer can create it first. It was
//! opened with `open_or_create` and no check, which iceoryx2 accepts whatever the creator set: a
//! deadline (every notify then fails with `MissedDeadline` and iceoryx2 logs it, once per compute
//! job) or notifier created/dropped events (the I/O thread woken for nothing). It is now refused
//! like a stream's wake-up service, naming the service and the field.

use core::time::Duration;

use iceoryx2::prelude::*;
use shm_types::services::{EVENT_MAX_LISTENERS, EVENT_MAX_NODES, EVENT_MAX_NOTIFIERS};
use shm_types::WeaverIpc;

fn precreate(
    ipc: &WeaverIpc,
    node: &Node<ipc::Service>,
    with: impl FnOnce(
        iceoryx2::service::builder::event::Builder<ipc::Service>,
    ) -> iceoryx2::service::builder::event::Builder<ipc::Service>,
) -> iceoryx2::service::port_factory::event::PortFactory<ipc::Service> {
    let name = ServiceName::new(&daemon::io::compute_done_service(ipc)).unwrap();
    let builder = node
        .service_builder(&name)
        .event()
        .max_notifiers(EVENT_MAX_NOTIFIERS)
        .max_listeners(EVENT_MAX_LISTENERS)
        .max_nodes(EVENT_MAX_NODES)
        .notifier_dead_event(EventId::new(shm_types::services::EVENT_NOTIFIER_DEAD));
    with(builder).create().unwrap()
}

#[test]
fn a_compute_done_service_precreated_with_a_deadline_is_refused() {
    let ipc = WeaverIpc::unique_for_test("compute_done_deadline");
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let _service = precreate(&ipc, &intruder, |b| b.deadline(Duration::from_millis(5)));
    let err = match daemon::io::compute_done_notifier(&ipc) {
        Ok(_) => panic!("a compute_done service with a deadline must be refused"),
        Err(e) => e.to_string(),
    };
    assert!(
        err.contains(&daemon::io::compute_done_service(&ipc))
            && err.contains("deadline_ns = 5000000, expected exactly none"),
        "{err}"
    );

    let daemon_node = ipc.node::<ipc::Service>("weaverd").unwrap();
    assert!(daemon::io::compute_done_event(&ipc, &daemon_node).is_err());
}

#[test]
fn a_compute_done_service_precreated_with_notifier_events_is_refused() {
    let ipc = WeaverIpc::unique_for_test("compute_done_events");
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let _service = precreate(&ipc, &intruder, |b| {
        b.notifier_created_event(EventId::new(7))
    });
    let err = match daemon::io::compute_done_notifier(&ipc) {
        Ok(_) => panic!("a compute_done service emitting notifier events must be refused"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("notifier_created_event = 7"), "{err}");
}

#[test]
fn a_compute_done_service_with_the_streams_settings_is_opened() {
    let ipc = WeaverIpc::unique_for_test("compute_done_same");
    let intruder = ipc.node::<ipc::Service>("intruder").unwrap();
    let _service = precreate(&ipc, &intruder, |b| b);
    let mut notify = daemon::io::compute_done_notifier(&ipc).expect("same settings");
    notify();
    // And with nobody before it, the daemon creates it (as the I/O thread does).
    let fresh = WeaverIpc::unique_for_test("compute_done_fresh");
    let node = fresh.node::<ipc::Service>("weaverd").unwrap();
    let _created = daemon::io::compute_done_event(&fresh, &node).expect("created");
    let mut notify =
        daemon::io::compute_done_notifier(&fresh).expect("opened by the compute thread");
    notify();
}
