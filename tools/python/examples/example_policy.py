"""Example policy process for the weaver planner daemon (runs against the demo daemon).

Stands in for a camera encoder plus a policy: publishes the task once, then per batch a few
latent frames at 5 Hz and one CandidateBatch of B random-walk candidates, and waits for the
daemon's decision before sampling the next. Prints one JSON line per decision and a final
``summary`` line; exits 0 when every batch got its decision, 3 when one did not come in time.

Start the demo daemon first (same domain), e.g.::

    target/release/weaverd --config tools/assets/weaverd-tiny.toml --domain lab1
    python tools/python/examples/example_policy.py --domain lab1 --batches 10

The defaults match the tiny demo model (2 views x 60 tokens x 256 features, 32-dim task
embedding, 15-step chunks).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import weaver_client as wc


def candidates(rng: np.random.Generator, n_candidates: int, n_steps: int) -> np.ndarray:
    """``[n_candidates, n_steps, 8]`` float32: smooth joint-velocity commands in [-1, 1] (1 = 0.2
    rad per 15 Hz step) and a gripper command; candidate 0 (the fallback) stands still."""
    steps = rng.normal(0.0, 0.05, size=(n_candidates, n_steps, wc.ACTION_DIM)).cumsum(axis=1)
    chunks = np.clip(steps, -0.3, 0.3).astype(np.float32)
    chunks[:, :, wc.ARM_JOINTS] = (rng.random((n_candidates, 1)) > 0.5).astype(np.float32)
    chunks[0] = 0.0
    return chunks


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a batch needs a frame before it, a shape no zero axis)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default=wc.DEFAULT_DOMAIN, help="iceoryx2 domain of the daemon")
    ap.add_argument("--root", default=None, help="iceoryx2 root directory (weaverd's [ipc] root)")
    ap.add_argument("--batches", type=int, default=10, help="batches to send")
    ap.add_argument("--candidates", type=positive_int, default=4, help="candidates per batch (B)")
    ap.add_argument("--steps", type=positive_int, default=15, help="15 Hz steps per candidate chunk")
    ap.add_argument("--budget-ms", type=float, default=600.0, help="deadline after publication [ms]")
    # Each batch names the newest frame sent before it: at least one.
    ap.add_argument("--frames-per-batch", type=positive_int, default=3, help="frames (at 5 Hz) before each batch")
    ap.add_argument("--views", type=positive_int, default=2)
    ap.add_argument("--tokens", type=positive_int, default=60, help="tokens per view")
    ap.add_argument("--features", type=positive_int, default=256, help="features per token")
    ap.add_argument("--task-dim", type=positive_int, default=32, help="task embedding length")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    client = wc.WeaverClient(args.domain, node_name="example_policy", root=args.root)
    client.subscribe_decisions()  # decisions keep no history: subscribe before the first batch
    instruction_id = 1
    client.send_task(instruction_id, "put the cube in the bowl", rng.standard_normal(args.task_dim))

    # Home pose of the reference planner [rad], gripper open.
    state = np.array([0.0934, 0.0723, -0.0319, -2.1738, -0.0193, 2.2641, 0.0716, 0.0], np.float32)
    latents = rng.standard_normal((args.views, args.tokens, args.features)).astype(np.float32)
    received, reasons = 0, {}
    for _ in range(args.batches):
        for _ in range(args.frames_per_batch):
            latents = (0.9 * latents + 0.1 * rng.standard_normal(latents.shape)).astype(np.float32)
            frame_seq = client.send_frame(latents, state)
            time.sleep(0.2)  # 5 Hz camera
        chunks = candidates(rng, args.candidates, args.steps)
        batch_seq = client.send_batch(chunks, frame_seq, instruction_id, budget_s=args.budget_ms * 1e-3)
        decision = client.wait_decision(batch_seq, timeout_s=args.budget_ms * 1e-3 + 2.0)
        if decision is None:
            print(json.dumps({"batch_seq": batch_seq, "decision": None}), flush=True)
            continue
        received += 1
        reasons[decision.reason.name] = reasons.get(decision.reason.name, 0) + 1
        # A real policy would now execute decision.positions through the control-loop plugin;
        # here the "robot" simply arrives at the last setpoint.
        if decision.executes:
            state = decision.positions[-1].astype(np.float32)
        print(
            json.dumps(
                {
                    "batch_seq": decision.batch_seq,
                    "reason": decision.reason.name,
                    "chosen_index": decision.chosen_index,
                    "advantages": [round(float(a), 6) for a in decision.advantages],
                    "latency_ms": round(decision.latency_s * 1e3, 3),
                    "on_time": decision.on_time,
                    "setpoints": list(decision.positions.shape),
                }
            ),
            flush=True,
        )
    print("summary " + json.dumps({"batches": args.batches, "decisions": received, "reasons": reasons}), flush=True)
    return 0 if received == args.batches else 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
