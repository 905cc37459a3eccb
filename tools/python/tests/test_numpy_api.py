"""The numpy-first API against real iceoryx2 ports (no daemon): what goes on the wire, what
comes back as arrays, and bad input refused before anything is sent."""

from __future__ import annotations

import ctypes
import time
from pathlib import Path

import numpy as np
import pytest

import weaver_client as wc


def test_module_is_the_installed_distribution():
    # tools/test.sh installs the package like a user; the tests must exercise that copy.
    from importlib.metadata import version

    assert version("weaver-client") == wc.__version__
    assert "site-packages" in Path(wc.__file__).parts or "site" in Path(wc.__file__).parts


def test_send_batch_lays_candidates_out_on_the_wire_rows(domain):
    sender = wc.WeaverClient(domain, node_name="sender")
    receiver = wc.WeaverClient(domain, node_name="receiver")
    inbox = receiver.input(wc.Stream.Batches)  # subscribe before publishing: no history
    chunks = np.arange(3 * 5 * 8, dtype=np.float32).reshape(3, 5, 8) / 1000.0
    now = wc.monotonic_ns()
    seq = sender.send_batch(chunks, frame_seq=7, instruction_id=9, budget_s=0.25, stamp_ns=now)
    msg = inbox.receive(timeout_s=5.0)
    assert msg is not None
    assert seq == 1 and msg.header.seq == 1
    assert (msg.n_candidates, msg.n_steps, msg.frame_seq, msg.instruction_id) == (3, 5, 7, 9)
    assert msg.deadline_ns == now + 250_000_000
    wire = np.ctypeslib.as_array(msg.chunks).reshape(wc.MAX_CANDIDATES, wc.MAX_CHUNK_STEPS, wc.ACTION_DIM)
    np.testing.assert_array_equal(wire[:3, :5], chunks)
    assert not wire[:3, 5:].any() and not wire[3:].any()


def test_send_frame_takes_the_layout_from_the_array(domain):
    sender = wc.WeaverClient(domain, node_name="camera")
    inbox = wc.WeaverClient(domain, node_name="daemon").input(wc.Stream.Frames)
    latents = np.random.default_rng(1).standard_normal((2, 60, 256)).astype(np.float32)
    state = np.linspace(-0.5, 0.5, 8)
    sender.send_frame(latents, state)
    msg = inbox.receive(timeout_s=5.0)
    assert (msg.n_views, msg.tokens_per_view, msg.features_per_token) == (2, 60, 256)
    np.testing.assert_array_equal(np.ctypeslib.as_array(msg.latents)[: latents.size], latents.ravel())
    np.testing.assert_array_equal(np.ctypeslib.as_array(msg.state), state.astype(np.float32))


@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.send_batch(np.zeros((2, 5, 7), np.float32), 1, 1),  # 7 action channels
        lambda c: c.send_batch(np.zeros((5, 8), np.float32), 1, 1),  # no candidate axis
        lambda c: c.send_batch(np.full((1, 5, 8), np.nan, np.float32), 1, 1),
        lambda c: c.send_batch(np.zeros((17, 5, 8), np.float32), 1, 1),  # > MAX_CANDIDATES
        lambda c: c.send_batch(np.zeros((1, 5, 8), np.float32), 1, 1, budget_s=0.0),
        lambda c: c.send_frame(np.zeros((3, 60, 256), np.float32), np.zeros(8)),  # 3 views
        lambda c: c.send_frame(np.zeros((2, 60, 256), np.float32), np.zeros(7)),
        lambda c: c.send_frame(np.full((1, 60, 256), np.inf, np.float32), np.zeros(8)),
        lambda c: c.send_task(1, "x", np.zeros(0, np.float32)),
        lambda c: c.send_task(1, "x" * 300, np.zeros(4, np.float32)),
    ],
)
def test_bad_arrays_raise_before_sending(domain, call):
    client = wc.WeaverClient(domain, node_name="bad")
    with pytest.raises(ValueError):
        call(client)
    assert all(out.seq == 0 for out in client._outputs.values()), "nothing may have been sent"


def _decision_message() -> wc.PlanDecision:
    m = wc.PlanDecision()
    m.header.fill(wc.MessageKind.PlanDecision, 4, 1_000)
    m.batch_seq, m.frame_seq, m.deadline_ns = 12, 30, 5_000_000
    m.received_ns, m.compute_start_ns, m.compute_end_ns, m.published_ns = 1_000, 2_000, 3_500_000, 4_000_000
    m.n_candidates, m.evaluated_candidates, m.chosen_index = 4, 3, 2
    m.reason = int(wc.DecisionReason.BestDegraded)
    m.advantages[:3] = [0.25, -0.5, 1.5]
    m.advantages[3] = 99.0  # not evaluated: must not show up
    m.model_id[:2] = [0xAB, 0x01]
    t = m.trajectory
    t.activation_ns, t.period_ns, t.n_samples = 10_000_000, 1_000_000, 3
    for k in range(4):  # sample 3 is beyond n_samples
        for c in range(8):
            t.positions[k * 8 + c] = k + c / 10
            t.velocities[k * 8 + c] = -(k + c / 10)
    return m


def test_decision_arrays_cover_only_the_valid_part():
    d = wc.Decision.from_message(_decision_message())
    assert d.batch_seq == 12 and d.reason is wc.DecisionReason.BestDegraded and not d.is_fallback
    np.testing.assert_array_equal(d.advantages, np.array([0.25, -0.5, 1.5], np.float32))
    assert d.positions.shape == (3, 8) and d.velocities.shape == (3, 8)
    assert d.positions[2, 7] == pytest.approx(2.7) and d.velocities[1, 0] == -1.0
    np.testing.assert_array_equal(d.sample_times_ns(), [10_000_000, 11_000_000, 12_000_000])
    assert d.compute_ns == 3_498_000 and d.latency_s == pytest.approx(3.999e-3)
    assert d.on_time and d.model_id.startswith("ab01")


def test_decision_copies_do_not_alias_the_message():
    m = _decision_message()
    d = wc.Decision.from_message(m)
    m.advantages[0] = 7.0
    m.trajectory.positions[0] = 7.0
    assert d.advantages[0] == 0.25 and d.positions[0, 0] == 0.0


def test_unknown_reason_is_a_validation_error():
    m = _decision_message()
    m.reason = 999
    with pytest.raises(wc.ValidationError) as err:
        wc.Decision.from_message(m)
    assert err.value.field == "reason"


def publish_decisions(daemon: wc.WeaverClient, batch_seqs) -> None:
    """Publishes a valid decision (``_decision_message``) answering each of ``batch_seqs``."""
    out = daemon.output(wc.Stream.Decisions)
    template = _decision_message()
    for batch_seq in batch_seqs:

        def fill(msg: wc.PlanDecision, seq: int, batch_seq: int = batch_seq) -> None:
            ctypes.memmove(ctypes.addressof(msg), ctypes.addressof(template), ctypes.sizeof(msg))
            msg.header.seq, msg.batch_seq = seq, batch_seq

        out.publish(fill)


def test_wait_decision_skips_other_batches(domain):
    daemon = wc.WeaverClient(domain, node_name="fake_daemon")
    policy = wc.WeaverClient(domain, node_name="policy")
    policy.subscribe_decisions()
    publish_decisions(daemon, (5, 6))
    d = policy.wait_decision(6, timeout_s=5.0)
    assert d is not None and d.batch_seq == 6
    assert policy.wait_decision(5, timeout_s=0.05) is None, "batch 5's decision was consumed"


def test_send_frame_sets_the_trial(domain):
    # A new trial_id is how a policy resets the daemon's context between episodes.
    sender = wc.WeaverClient(domain, node_name="camera")
    inbox = wc.WeaverClient(domain, node_name="daemon").input(wc.Stream.Frames)
    latents = np.zeros((1, 60, 256), np.float32)
    sender.send_frame(latents, np.zeros(8))
    sender.send_frame(latents, np.zeros(8), trial_id=5)
    assert [inbox.receive(timeout_s=5.0).trial_id for _ in range(2)] == [0, 5]


def test_module_doc_names_the_current_type_names():
    # Type names are versioned per message; the module's documentation must list the current ones.
    for t in wc.WIRE_TYPES:
        assert t.type_name() in wc.__doc__, t.type_name()
    assert ".v1``)" not in wc.__doc__


def test_wait_decision_with_no_time_left_still_takes_a_waiting_decision(domain):
    # The deadline was checked before looking: with timeout 0 (or the time spent skipping other
    # batches' decisions) a decision already in the buffer was never returned.
    daemon = wc.WeaverClient(domain, node_name="fake_daemon")
    policy = wc.WeaverClient(domain, node_name="policy")
    policy.subscribe_decisions()
    publish_decisions(daemon, (4, 5))
    time.sleep(0.1)
    d = policy.wait_decision(5, timeout_s=0)
    assert d is not None and d.batch_seq == 5
    assert policy.wait_decision(5, timeout_s=0) is None
