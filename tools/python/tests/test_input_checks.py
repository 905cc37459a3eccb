"""The publish helpers refuse what the daemon would refuse (or what would go on the wire
misaligned or wrapped) with a ValueError naming the offending element, before anything is loaned
or sent: the caller learns why at the call, not from a fallback decision later."""

from __future__ import annotations

import time

import numpy as np
import pytest

import weaver_client as wc

STEP = [0.0] * wc.ACTION_DIM


def assert_nothing_sent(client: wc.WeaverClient) -> None:
    assert all(out.seq == 0 for out in client._outputs.values()), "nothing may have been sent"


@pytest.mark.parametrize(
    "chunks, where",
    [
        ([[STEP, STEP], [STEP], [STEP, STEP, STEP]], r"chunks\[1\]: 1 steps"),  # ragged candidates
        ([[STEP[:7], STEP[:7] + [0.0] * 2]], r"chunks\[0\]\[0\].*7 values"),  # 7 + 9 = 16 values
        ([[STEP, STEP], [STEP, STEP[:7] + [0.0, 0.0]]], r"chunks\[1\]\[1\].*9 values"),
        ([], "no candidates"),
    ],
)
def test_nested_batch_lists_are_checked_per_candidate_and_step(domain, chunks, where):
    client = wc.WeaverClient(domain, node_name="ragged")
    with pytest.raises(ValueError, match=where):
        client.publish_batch(chunks, 1, 2, 3)
    assert_nothing_sent(client)


def test_nested_batch_list_goes_on_the_wire_rows_in_order(domain):
    sender = wc.WeaverClient(domain, node_name="sender")
    inbox = wc.WeaverClient(domain, node_name="receiver").input(wc.Stream.Batches)
    chunks = [[[(c * 4 + s) / 16 + k / 256 for k in range(wc.ACTION_DIM)] for s in range(2)] for c in range(3)]
    sender.publish_batch(chunks, 1, wc.monotonic_ns() + 10**9, 3)
    msg = inbox.receive(timeout_s=5.0)
    wire = np.ctypeslib.as_array(msg.chunks).reshape(wc.MAX_CANDIDATES, wc.MAX_CHUNK_STEPS, wc.ACTION_DIM)
    np.testing.assert_array_equal(wire[:3, :2], np.array(chunks, np.float32))


def _chunks(**at: float) -> np.ndarray:
    """[2, 5, 8] commands inside every range, with `at` = {"c_s_k": value} overrides."""
    arr = np.full((2, 5, 8), 0.5, np.float32)
    for key, v in at.items():
        c, s, k = (int(x) for x in key[1:].split("_"))
        arr[c, s, k] = v
    return arr


@pytest.mark.parametrize(
    "call, where",
    [
        (lambda c: c.send_batch(_chunks(x1_2_3=1.5), 1, 1), r"chunks\[1, 2, 3\] \(flat index 59\).*joint"),
        (lambda c: c.send_batch(_chunks(x0_0_0=-1.0001), 1, 1), r"chunks\[0, 0, 0\] \(flat index 0\)"),
        (lambda c: c.send_batch(_chunks(x0_4_7=-0.1), 1, 1), r"chunks\[0, 4, 7\] \(flat index 39\).*gripper"),
        (lambda c: c.send_batch(_chunks(x1_0_7=1.01), 1, 1), r"chunks\[1, 0, 7\].*gripper"),
        (lambda c: c.publish_batch([[STEP[:7] + [float("nan")]]], 1, 2, 3), r"chunks\[0, 0, 7\]"),
        (lambda c: c.publish_batch(_chunks(x0_1_1=2.0), 1, 2, 3), r"chunks\[0, 1, 1\]"),
        (lambda c: c.send_frame(np.zeros((1, 60, 256)), [0, 0, 7.0, 0, 0, 0, 0, 0.5]), r"state\[2\].*one turn"),
        (lambda c: c.send_frame(np.zeros((1, 60, 256)), [0, 0, 0, 0, 0, 0, 0, 1.2]), r"state\[7\].*gripper"),
        (lambda c: c.send_frame(np.zeros((1, 60, 256)), [0, 0, 0, 0, 0, 0, 0, -0.2]), r"state\[7\]"),
        (lambda c: c.publish_frame([0.0] * 16, [0.0] * 6 + [float("nan"), 0.0], 1, 4, 4), r"state\[6\]"),
        (lambda c: c.publish_frame([0.0] * 15 + [float("inf")], [0.0] * 8, 1, 4, 4), "latents: flat index 15"),
        (lambda c: c.publish_frame([0.0] * 3 + [1e30] + [0.0] * 12, [0.0] * 8, 1, 4, 4), "latents: .*3 .*beyond"),
        (lambda c: c.send_frame(np.full((1, 4, 4), -1.0001e4), np.zeros(8)), "latents: flat index 0 .*beyond"),
        (lambda c: c.publish_task(1, "x", [0.0, float("nan")]), "embedding: flat index 1 is NaN"),
        (lambda c: c.publish_task(1, "x", [0.0, float("-inf")]), "embedding: flat index 1 is NaN or infinite"),
        (lambda c: c.publish_task(1, "x", [0.0, 0.0, 1e30]), "embedding: flat index 2 .*beyond"),
        (lambda c: c.send_task(1, "x", np.array([0.5, -2e4], np.float32)), "embedding: flat index 1 .*beyond"),
        (lambda c: c.send_robot_state(np.zeros(7), np.zeros(7), float("nan")), r"^gripper = nan"),
        (lambda c: c.send_robot_state(np.zeros(7), np.zeros(7), 1.2), "^gripper"),
        (lambda c: c.publish_robot_state([0.0] * 6 + [-6.3], [0.0] * 7, 0.5), r"q\[6\]"),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 3 + [float("inf")] + [0.0] * 3, 0.5), r"dq\[3\]"),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 4 + [-150.0] + [0.0] * 2, 0.5), r"dq\[4\].*beyond"),
        (lambda c: c.send_robot_state(np.zeros(7), np.full(7, 1e300), 0.5), r"dq\[0\].*beyond"),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, plugin_status=5), "plugin_status 5"),
        # The commanded joints, checked like the measured ones; NaN only with nothing to command.
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, commanded_q=[0.0] * 6 + [6.3]), r"commanded_q\[6\]"),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, commanded_q=[float("nan")] * 7), r"commanded_q\[0\]"),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, commanded_q=[0.0] * 6), "commanded_q must have 7"),
        (lambda c: c.send_robot_state(np.zeros(7), np.zeros(7), 0.5, commanded_q_rad=np.full(7, np.inf)), "commanded_q_rad"),
    ],
)
def test_values_the_daemon_refuses_raise_naming_the_element(domain, call, where):
    client = wc.WeaverClient(domain, node_name="ranges")
    with pytest.raises(ValueError, match=where):
        call(client)
    assert_nothing_sent(client)


def test_the_edges_of_every_range_are_accepted(domain):
    client = wc.WeaverClient(domain, node_name="edges")
    edges = np.zeros((1, 2, 8), np.float32)
    edges[0, 0, :7], edges[0, 1, :7] = wc.CHUNK_JOINT_COMMAND_MAX, -wc.CHUNK_JOINT_COMMAND_MAX
    edges[0, 0, 7], edges[0, 1, 7] = wc.CHUNK_GRIPPER_MIN, wc.CHUNK_GRIPPER_MAX
    assert client.send_batch(edges, 1, 1) == 1
    # 6.283 < 2π in float32 too; gripper 1.05 within the 0.1 slack.
    assert client.send_frame(np.zeros((1, 60, 256)), [6.283, -6.283, 0, 0, 0, 0, 0, 1.05]) == 1
    assert client.send_robot_state(np.full(7, -6.283), np.zeros(7), -0.05) == 1
    assert client.send_robot_state(np.zeros(7), np.zeros(7), 0.5, commanded_q_rad=np.full(7, 6.283)) == 2
    # Nothing to command (NO_STATE): the plugin publishes NaN.
    nothing = client.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, wc.PLUGIN_STATUS_NO_STATE, commanded_q=[float("nan")] * 7)
    assert nothing == 3
    fastest = np.array([wc.MAX_MEASURED_JOINT_VELOCITY_RAD_S, -wc.MAX_MEASURED_JOINT_VELOCITY_RAD_S] + [2.61] * 5)
    assert client.send_robot_state(np.zeros(7), fastest, 0.5) == 4
    bounds = np.array([[[wc.MAX_LATENT_ABS, -wc.MAX_LATENT_ABS]]], np.float32)
    assert client.send_frame(bounds, np.zeros(8)) == 2
    assert client.publish_task(1, "x", [wc.MAX_TASK_EMBEDDING_ABS, -wc.MAX_TASK_EMBEDDING_ABS]) == 1



BATCH = np.zeros((1, 2, 8), np.float32)
FRAME = np.zeros((1, 60, 256), np.float32)


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda c: c.send_batch(BATCH, frame_seq=-1, instruction_id=1), ValueError),
        (lambda c: c.send_batch(BATCH, 1, instruction_id=-1), ValueError),
        (lambda c: c.send_batch(BATCH, 1, 1, stamp_ns=-5), ValueError),
        (lambda c: c.send_batch(BATCH, 1 << 64, 1), ValueError),
        (lambda c: c.send_batch(BATCH, 1, 1, budget_s=float("inf")), ValueError),
        (lambda c: c.send_batch(BATCH, 1, 1, budget_s=float("nan")), ValueError),
        (lambda c: c.send_batch(BATCH, 1, 1, budget_s=1e20), ValueError),  # deadline past 2^64 ns
        (lambda c: c.send_batch(BATCH, 1, 1, deadline_ns=1.5e12), TypeError),
        (lambda c: c.publish_batch(BATCH, 1, -2, 3), ValueError),
        (lambda c: c.publish_batch(BATCH.ravel(), 1, 2, 3, n_candidates=1.0, n_steps=2), TypeError),
        (lambda c: c.publish_frame(FRAME, [0.0] * 8, 1, 60, 256, trial_id=-1), ValueError),
        (lambda c: c.publish_frame(FRAME, [0.0] * 8, 1.0, 60, 256), TypeError),
        (lambda c: c.send_frame(FRAME, np.zeros(8), stamp_ns=-1), ValueError),
        (lambda c: c.send_task(-1, "x", np.ones(4, np.float32)), ValueError),
        (lambda c: c.publish_task(2.5, "x", [1.0]), TypeError),
        (lambda c: c.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, plugin_status=1 << 32), ValueError),
        (lambda c: c.send_robot_state(np.zeros(7), np.zeros(7), 0.5, stamp_ns=2.0**70), TypeError),
    ],
)
def test_integer_arguments_are_checked_before_anything_is_sent(domain, call, error):
    client = wc.WeaverClient(domain, node_name="ints")
    with pytest.raises(error):
        call(client)
    assert_nothing_sent(client)


def test_a_refused_call_does_not_use_up_a_sequence_number(domain):
    sender = wc.WeaverClient(domain, node_name="sender")
    inbox = wc.WeaverClient(domain, node_name="receiver").input(wc.Stream.Batches)
    with pytest.raises(TypeError):
        sender.send_batch(BATCH, 1, 1, deadline_ns=1.5e12)
    # numpy integers are integers; the first batch that is sent is seq 1.
    deadline = wc.monotonic_ns() + 2_000_000_000
    assert sender.send_batch(BATCH, np.uint64(7), np.int32(9), deadline_ns=np.int64(deadline)) == 1
    msg = inbox.receive(timeout_s=5.0)
    assert (msg.header.seq, msg.frame_seq, msg.instruction_id, msg.deadline_ns) == (1, 7, 9, deadline)


# With explicit counts, an array's shape must be the counts' shape: a time-major (T, B, 8) batch
# or a features-major frame has the right element total and would go on the wire scrambled.
@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.publish_batch(
            np.zeros((15, 4, 8), np.float32), 1, wc.monotonic_ns() + 600_000_000, 3, n_candidates=4, n_steps=15
        ),
        lambda c: c.publish_frame(np.zeros((2, 64, 240), np.float32), [0, -0.3, 0, -2, 0, 1.8, 0.8, 0], 2, 240, 64),
    ],
)
def test_explicit_counts_must_match_the_array_shape(domain, call):
    client = wc.WeaverClient(domain, node_name="shape")
    with pytest.raises(ValueError, match="shape"):
        call(client)
    assert_nothing_sent(client)


def test_a_flat_buffer_with_explicit_counts_is_taken_as_it_is(domain):
    client = wc.WeaverClient(domain, node_name="flat")
    deadline = wc.monotonic_ns() + 10**9
    assert client.publish_batch(np.zeros(4 * 15 * 8, np.float32), 1, deadline, 3, n_candidates=4, n_steps=15) == 1


# Time fields are absolute CLOCK_MONOTONIC ns: a budget passed as a deadline, or a wall-clock
# stamp, is refused before anything is sent (the daemon would answer candidate 0 for every batch,
# or refuse every message as stamped in the future).
@pytest.mark.parametrize(
    "call, match",
    [
        (lambda c: c.publish_batch(BATCH, 1, 600_000_000, 3), "not a budget"),
        (lambda c: c.send_batch(BATCH, 1, 1, deadline_ns=600_000_000), "not a budget"),
        (lambda c: c.send_frame(FRAME, np.zeros(8), stamp_ns=time.time_ns()), "not wall-clock"),
        (
            lambda c: c.send_robot_state(np.zeros(7), np.zeros(7), 0.0, stamp_ns=wc.monotonic_ns() + 10_000_000),
            "ahead of CLOCK_MONOTONIC",
        ),
        (lambda c: c.send_task(1, "x", np.ones(4, np.float32), stamp_ns=time.time_ns()), "not wall-clock"),
    ],
)
def test_time_fields_the_daemon_refuses_are_refused(domain, call, match):
    client = wc.WeaverClient(domain, node_name="times")
    with pytest.raises(ValueError, match=match):
        call(client)
    assert_nothing_sent(client)


# A count given alone was replaced by the array's: (4, 10, 8) with n_candidates=2 sent 4.
@pytest.mark.parametrize(
    "counts",
    [{"n_candidates": 2}, {"n_steps": 9}],
)
def test_a_count_given_alone_must_agree_with_the_chunks(domain, counts):
    client = wc.WeaverClient(domain, node_name="count_alone")
    deadline = wc.monotonic_ns() + 10**9
    with pytest.raises(ValueError, match=next(iter(counts))):
        client.publish_batch(np.zeros((4, 10, 8), np.float32), 1, deadline, 3, **counts)
    assert_nothing_sent(client)
    assert client.publish_batch(np.zeros((4, 10, 8), np.float32), 1, deadline, 3, n_candidates=4) == 1
