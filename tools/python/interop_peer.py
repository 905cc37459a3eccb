"""Python side of the Rust<->Python interop test (shm_types/tests/python_interop.rs).

Subscribes to decisions, publishes one LatentFrame filled with the known pattern below, then
waits for a PlanDecision and prints its fields as one JSON line. Exit codes: 0 ok, 3 timeout.

Pattern (the Rust test builds the same frame independently): 2 views x 240 tokens x 64 features,
latents[i] = ((i * 7919) % 65536) / 256 - 128 (exact in float32), state[j] = j / 8 - 0.5,
header seq 1, stamp_ns 123456789; everything else zero.
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import weaver_client as wc  # noqa: E402

N_VIEWS, TOKENS, FEATURES = 2, 240, 64
STAMP_NS = 123_456_789


def pattern() -> list:
    return [((i * 7919) % 65536) / 256.0 - 128.0 for i in range(N_VIEWS * TOKENS * FEATURES)]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--domain", required=True)
    parser.add_argument("--timeout-s", type=float, default=30.0)
    args = parser.parse_args()

    client = wc.WeaverClient(args.domain, node_name="interop_py")
    client.subscribe_decisions()  # before the frame: the Rust side answers once it has it
    seq = client.publish_frame(
        pattern(),
        [j / 8.0 - 0.5 for j in range(wc.STATE_DIM)],
        N_VIEWS,
        TOKENS,
        FEATURES,
        stamp_ns=STAMP_NS,
    )
    assert seq == 1
    d = client.receive_decision(timeout_s=args.timeout_s)
    if d is None:
        print("no PlanDecision received", file=sys.stderr)
        return 3
    t = d.trajectory
    print(
        json.dumps(
            {
                "magic": d.header.magic,
                "kind": d.header.kind,
                "seq": d.header.seq,
                "stamp_ns": d.header.stamp_ns,
                "batch_seq": d.batch_seq,
                "frame_seq": d.frame_seq,
                "deadline_ns": d.deadline_ns,
                "noise_seed": d.noise_seed,
                "chosen_index": d.chosen_index,
                "reason": d.reason_enum().name,
                "n_candidates": d.n_candidates,
                "evaluated_candidates": d.evaluated_candidates,
                "model_id": bytes(d.model_id).hex(),
                "advantages": list(d.advantages[: d.evaluated_candidates]),
                "activation_ns": t.activation_ns,
                "period_ns": t.period_ns,
                "n_samples": t.n_samples,
                "last_position": t.position(t.n_samples - 1),
                "first_velocity": t.velocity(0),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
