"""Python side of the Rust<->Python interop test (shm_types/tests/python_interop.rs).

Default mode: subscribes to decisions, publishes one LatentFrame filled with the known pattern below, then
waits for a PlanDecision and prints its fields as one JSON line. Exit codes: 0 ok, 3 timeout.

Pattern (the Rust test builds the same frame independently): 2 views x 240 tokens x 64 features,
latents[i] = ((i * 7919) % 65536) / 256 - 128 (exact in float32), state[j] = j / 8 - 0.5,
header seq 1, stamp_ns 123456789; everything else zero. It then publishes a TaskEmbedding,
a CandidateBatch and a RobotState with the patterns in main() (seq 1 each).

`--sigint`: creates ports, prints "ready", waits for decisions; prints "KeyboardInterrupt" if SIGINT
stops it.

`--bad-input`: calls every publish helper with out-of-contract arguments; each must raise
ValueError (TypeError for a float where an integer belongs) before anything is sent. Prints one
line per rejection; exits 0 if all were rejected.

`--incompatible`: opens the (existing) frames service with a mirror of the right type name but two
floats too few, which iceoryx2 must refuse; prints the error and exits 0 if it was refused, 4 if not.
"""

import argparse
import ctypes
import json
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import iceoryx2 as iox2  # noqa: E402
import weaver_client as wc  # noqa: E402

N_VIEWS, TOKENS, FEATURES = 2, 240, 64
STAMP_NS = 123_456_789
TASK_TEXT = "pick up the red block — bitte"


def pattern() -> list:
    return [((i * 7919) % 65536) / 256.0 - 128.0 for i in range(N_VIEWS * TOKENS * FEATURES)]


class ShortLatentFrame(ctypes.Structure):
    """LatentFrame's type name on a layout 8 bytes short (4 would vanish in the 8-byte tail padding)."""

    _fields_ = wc.LatentFrame._fields_[:-1] + [("latents", ctypes.c_float * (wc.MAX_LATENT_ELEMENTS - 2))]

    @staticmethod
    def type_name() -> str:
        return wc.LatentFrame.type_name()


def open_incompatible(domain: str) -> int:
    ipc = wc.WeaverIpc(domain)
    node = ipc.node("interop_py_bad")
    try:
        node.service_builder(iox2.ServiceName.new(ipc.data_name(wc.Stream.Frames))).publish_subscribe(
            ShortLatentFrame
        ).open()
    except Exception as e:  # noqa: BLE001
        print(f"{type(e).__name__}: {e}")
        return 0
    print("opened a service with a mismatched payload size", file=sys.stderr)
    return 4


def wait_for_sigint(domain: str, timeout_s: float) -> int:
    # A process started with SIGINT ignored (a background job of a non-interactive shell, which is
    # how some CI runners start the suite) keeps it ignored, and Python installs no handler. Give
    # the peer the handler an interactive program has, before the client exists: what is tested
    # is that the client keeps it.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    client = wc.WeaverClient(domain, node_name="interop_py_sigint")
    client.output(wc.Stream.Frames)
    client.subscribe_decisions()
    # Block in the client's own wait, as a policy process does between batches. It waits in
    # slices of at most 100 ms, which also matters here: a process-directed SIGINT may land on any
    # thread that does not block it, e.g. numpy's OpenBLAS worker, and Python then runs its handler
    # in the main thread only at the next bytecode boundary (one long sleep would postpone it to
    # its end: the flake this replaced). A handler of iceoryx2's would swallow the signal wherever
    # it landed.
    deadline = time.monotonic() + timeout_s
    try:
        # Inside the try: the test signals as soon as it reads this line, possibly before
        # print has returned.
        print("ready", flush=True)
        while time.monotonic() < deadline:
            client.receive_decision(timeout_s=0.05)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", flush=True)
        return 0
    print("SIGINT was swallowed", file=sys.stderr)
    return 5


def reject_bad_input(domain: str) -> int:
    client = wc.WeaverClient(domain, node_name="interop_py_bad_input")
    state = [0.0] * wc.STATE_DIM
    step = [0.0] * wc.ACTION_DIM
    cases = {
        "frame n_views 3": lambda: client.publish_frame([0.0] * 3 * 4, state, 3, 2, 2),
        "frame tokens 241": lambda: client.publish_frame([0.0] * 241, state, 1, 241, 1),
        "frame 240x256 per view": lambda: client.publish_frame([0.0] * 61_440, state, 1, 240, 256),
        "frame latents too short": lambda: client.publish_frame([0.0] * 10, state, 1, 4, 4),
        "frame state of 7": lambda: client.publish_frame([0.0] * 16, state[:7], 1, 4, 4),
        "task text 257 bytes": lambda: client.publish_task(1, "x" * 257, [0.0]),
        "task empty embedding": lambda: client.publish_task(1, "ok", []),
        "task embedding 1025": lambda: client.publish_task(1, "ok", [0.0] * 1025),
        "batch 17 candidates": lambda: client.publish_batch([[step]] * 17, 1, 2, 3),
        "batch 33 steps": lambda: client.publish_batch([[step] * 33], 1, 2, 3),
        "batch short chunks": lambda: client.publish_batch([0.0] * 7, 1, 2, 3, n_candidates=1, n_steps=1),
        "robot q of 6": lambda: client.publish_robot_state([0.0] * 6, [0.0] * 7, 0.0),
        # What the daemon would refuse, or what would reach the wire misaligned or wrapped.
        "batch ragged candidates": lambda: client.publish_batch([[step, step], [step], [step] * 3], 1, 2, 3),
        "batch joint command 1.5": lambda: client.publish_batch([[[1.5] + step[1:]]], 1, 2, 3),
        "batch frame_seq -1": lambda: client.publish_batch([[step]], -1, 2, 3),
        "batch float deadline": lambda: client.publish_batch([[step]], 1, 1.5e12, 3),
        "frame joint beyond a turn": lambda: client.publish_frame([0.0] * 16, [7.0] + state[1:], 1, 4, 4),
        "robot gripper NaN": lambda: client.publish_robot_state([0.0] * 7, [0.0] * 7, float("nan")),
        "robot commanded NaN": lambda: client.publish_robot_state([0.0] * 7, [0.0] * 7, 0.5, commanded_q=[float("nan")] * 7),
    }
    accepted = []
    for name, call in cases.items():
        try:
            call()
            accepted.append(name)
        except (ValueError, TypeError) as e:
            print(f"rejected {name}: {e}")
    if accepted:
        print(f"accepted: {accepted}", file=sys.stderr)
        return 6
    return 0


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--domain", required=True)
    parser.add_argument("--timeout-s", type=float, default=30.0)
    parser.add_argument("--incompatible", action="store_true")
    parser.add_argument("--sigint", action="store_true")
    parser.add_argument("--bad-input", action="store_true")
    args = parser.parse_args()
    if args.bad_input:
        return reject_bad_input(args.domain)
    if args.sigint:
        return wait_for_sigint(args.domain, args.timeout_s)
    if args.incompatible:
        return open_incompatible(args.domain)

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
    # The other helpers, with patterns exact in float32 (the Rust test rebuilds each message).
    client.publish_task(77, TASK_TEXT, [i / 64.0 - 1.0 for i in range(128)], stamp_ns=1_000)
    # Dyadic (exact in float32) and inside the documented command ranges ([-1, 1], gripper [0, 1]).
    chunks = [[[(c + s / 16.0 + k / 256.0) / 4.0 for k in range(wc.ACTION_DIM)] for s in range(15)] for c in range(3)]
    client.publish_batch(chunks, frame_seq=1, deadline_ns=987_654_321, instruction_id=77, stamp_ns=1_500)
    client.publish_robot_state(
        [j * 0.25 - 1.0 for j in range(7)],
        [0.5 - j * 0.125 for j in range(7)],
        0.75,
        plugin_status=3,
        stamp_ns=2_000,
        commanded_gripper=0.5,
        commanded_q=[j * 0.25 - 1.0 + 1 / 64 for j in range(7)],
    )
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
