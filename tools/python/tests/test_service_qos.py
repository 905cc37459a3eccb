"""A service a peer created first with other settings is refused, as in Rust: iceoryx2 opens an
existing service whenever its limits are at least the requested ones, so a `decisions` service
admitting two publishers (a second "planner") would otherwise be used silently."""

from __future__ import annotations

import iceoryx2 as iox2
import pytest

import weaver_client as wc


def test_a_decisions_service_precreated_with_two_publishers_is_refused(domain):
    ipc = wc.WeaverIpc(domain)
    intruder = ipc.node("intruder")
    qos = wc.Stream.Decisions.qos
    _service = (
        intruder.service_builder(iox2.ServiceName.new(ipc.data_name(wc.Stream.Decisions)))
        .publish_subscribe(wc.PlanDecision)
        .max_publishers(2)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(1)
        .history_size(qos.history)
        .enable_safe_overflow(True)
        .create()
    )
    with pytest.raises(wc.QosMismatch, match="max_publishers = 2, expected exactly 1") as err:
        ipc.data_service(ipc.node("tool"), wc.Stream.Decisions)
    assert (err.value.field, err.value.expected, err.value.found) == ("max_publishers", 1, 2)
    # The stream's own QoS opens as before.
    ipc.data_service(ipc.node("tool2"), wc.Stream.Frames)


def test_an_event_service_precreated_with_a_deadline_is_refused(domain):
    # iceoryx2 checks on open only what the builder sets: a deadline set by whoever created the
    # wake-up service makes every notify fail with MissedDeadline after that much silence.
    ipc = wc.WeaverIpc(domain)
    intruder = ipc.node("intruder")
    _service = (
        intruder.service_builder(iox2.ServiceName.new(ipc.event_name(wc.Stream.Frames)))
        .event()
        .max_notifiers(wc.EVENT_MAX_NOTIFIERS)
        .max_listeners(wc.EVENT_MAX_LISTENERS)
        .max_nodes(wc.EVENT_MAX_NODES)
        .notifier_dead_event(iox2.EventId.new(wc.EVENT_NOTIFIER_DEAD))
        .deadline(iox2.Duration.from_millis(5))
        .create()
    )
    with pytest.raises(wc.QosMismatch, match="deadline_ns = 5000000, expected exactly none") as err:
        ipc.event_service(ipc.node("tool"), wc.Stream.Frames)
    assert (err.value.field, err.value.expected, err.value.found) == ("deadline_ns", None, 5_000_000)
    # The stream's own settings open as before.
    ipc.event_service(ipc.node("tool2"), wc.Stream.Task)
