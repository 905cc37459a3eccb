"""Waits without a limit (``timeout_s=None`` or infinity) block until the message arrives, in
bounded slices (Ctrl-C stays responsive, no busy-spin), instead of raising OverflowError."""

from __future__ import annotations

import math
import threading
import time

import pytest

import weaver_client as wc
from test_numpy_api import publish_decisions


class SpyListener:
    """Records the length of every blocking wait [ms] of the wrapped listener."""

    def __init__(self, inner):
        self.inner = inner
        self.waits_ms: list[int] = []

    def timed_wait(self, duration):
        self.waits_ms.append(duration.as_millis())
        return self.inner.timed_wait(duration)


def publish_decision_later(daemon: wc.WeaverClient, batch_seqs, delay_s: float = 0.35) -> threading.Thread:
    daemon.output(wc.Stream.Decisions)  # the port exists before the waiter looks

    def run() -> None:
        time.sleep(delay_s)
        publish_decisions(daemon, batch_seqs)

    thread = threading.Thread(target=run)
    thread.start()
    return thread


@pytest.mark.parametrize("timeout_s", [math.inf, None])
def test_unlimited_waits_return_the_message(domain, timeout_s):
    daemon = wc.WeaverClient(domain, node_name="fake_daemon")
    policy = wc.WeaverClient(domain, node_name="policy")
    policy.subscribe_decisions()
    spy = SpyListener(policy._inputs[wc.Stream.Decisions].listener)
    policy._inputs[wc.Stream.Decisions].listener = spy
    thread = publish_decision_later(daemon, [5, 6, 7])
    try:
        d = policy.wait_decision(6, timeout_s=timeout_s)
        assert d is not None and d.batch_seq == 6
        assert policy.next_decision(timeout_s=timeout_s).batch_seq == 7
    finally:
        thread.join()
    # It blocked (the decisions came 0.35 s later) and never for longer than one slice.
    assert spy.waits_ms and all(1 <= ms <= wc.WAIT_SLICE_S * 1000 for ms in spy.waits_ms), spy.waits_ms


def status_stream(domain):
    """A monitor subscribed to Status and the fake daemon's Status output."""
    daemon = wc.WeaverClient(domain, node_name="fake_daemon")
    monitor = wc.WeaverClient(domain, node_name="monitor")
    monitor.input(wc.Stream.Status)
    return monitor, daemon.output(wc.Stream.Status)


def test_unlimited_status_wait(domain):
    monitor, out = status_stream(domain)

    def fill(msg: wc.Status, seq: int) -> None:
        msg.header.fill(wc.MessageKind.Status, seq, 1_000)
        msg.state, msg.frames_received = int(wc.DaemonState.Ready), 3
        msg.log_state, msg.log_records_dropped = int(wc.LogState.Failed), 5

    timer = threading.Timer(0.2, lambda: out.publish(fill))
    timer.start()
    try:
        report = monitor.status_report(timeout_s=math.inf)
    finally:
        timer.join()
    assert report.state is wc.DaemonState.Ready and report.frames_received == 3
    assert report.log_state is wc.LogState.Failed and report.log_records_dropped == 5


def test_a_nan_timeout_is_refused(domain):
    client = wc.WeaverClient(domain, node_name="nan")
    with pytest.raises(ValueError, match="NaN"):
        client.next_decision(timeout_s=math.nan)


@pytest.mark.parametrize("field", ["state", "log_state"])
def test_a_status_with_an_unknown_state_is_refused_as_rust_refuses_it(domain, field):
    # Only the header was checked: a daemon of another version (or garbage) handed back a Status
    # whose state StatusReport could not name.
    monitor, out = status_stream(domain)

    def fill(msg: wc.Status, seq: int) -> None:
        msg.header.fill(wc.MessageKind.Status, seq, 1_000)
        msg.state, msg.log_state = int(wc.DaemonState.Ready), int(wc.LogState.Writing)
        setattr(msg, field, 9)

    out.publish(fill)
    with pytest.raises(wc.ValidationError) as err:
        monitor.receive_status(timeout_s=2.0)
    assert err.value.field == field
