"""The publish helpers refuse what the daemon would refuse (or what would go on the wire
misaligned or wrapped) with a ValueError naming the offending element, before anything is loaned
or sent: the caller learns why at the call, not from a fallback decision later."""

from __future__ import annotations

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
    sender.publish_batch(chunks, 1, 2, 3)
    msg = inbox.receive(timeout_s=5.0)
    wire = np.ctypeslib.as_array(msg.chunks).reshape(wc.MAX_CANDIDATES, wc.MAX_CHUNK_STEPS, wc.ACTION_DIM)
    np.testing.assert_array_equal(wire[:3, :2], np.array(chunks, np.float32))
