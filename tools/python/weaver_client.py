"""Python client of the weaver planner daemon.

The camera encoder and the policy are usually Python processes. This module gives them:

* ``ctypes`` mirrors of every wire message of the Rust crate ``shm_types`` (same field names,
  same layout, same iceoryx2 type names), checked against the Rust definitions by
  ``shm_types/tests/python_layout.rs``. Type names are versioned per message,
  ``weaver.<Name>.v<N>``, N bumped whenever that message's fields change: now
  ``weaver.MessageHeader.v1``, ``weaver.LatentFrame.v2``, ``weaver.TaskEmbedding.v1``,
  ``weaver.CandidateBatch.v1``, ``weaver.RobotState.v4``, ``weaver.SetpointTrajectory.v1``,
  ``weaver.PlanDecision.v3`` and ``weaver.Status.v5`` (a peer on another version cannot open
  the service; a new enum value such as a decision reason is a new version too);
* :class:`WeaverIpc`: the iceoryx2 config (file prefix ``weaver_<domain>_``), service names
  (``weaver/<domain>/<stream>`` and ``.../event``) and QoS, built exactly as
  ``shm_types::services::WeaverIpc`` builds them, so Python and Rust open identical services;
* :class:`WeaverClient`: publish frames, task embeddings, candidate batches and robot states, and
  receive decisions and status reports, writing each message in place in shared memory.

Install with ``pip install ./tools/python`` (distribution ``weaver-client``; requires
``iceoryx2==0.10.0``, the exact version of the Rust crate: iceoryx2 refuses to talk across any
version difference, and ``numpy``). The numpy-first API (``send_frame``, ``send_task``,
``send_batch``, ``wait_decision`` returning a :class:`Decision` of arrays) takes shapes from the
arrays; the older ``publish_*`` helpers also take plain sequences or float32 buffers.
``tools/python/examples/example_policy.py`` is a complete policy process.

Run ``python weaver_client.py layout [--domain D]`` to print the mirrors' layout, constants and
service definitions as JSON (used by the Rust layout test).
"""

from __future__ import annotations

import ctypes
import enum
import json
import math
import operator
import os
import signal
import sys
import threading
import time
from ctypes import c_double, c_float, c_uint8, c_uint16, c_uint32, c_uint64
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union

import iceoryx2 as iox2
import numpy as np
from numpy.typing import NDArray

__version__ = "0.1.0"  # the distribution's version (tools/python/pyproject.toml)

# ----------------------------------------------------------------------------- constants
# Mirrors shm_types/src/limits.rs; the layout test compares every value.

MAGIC = 0x31525657  # ASCII "WVR1" read as a little-endian u32
SCHEMA_VERSION = 1
MAX_VIEWS = 2
MAX_LATENT_ELEMENTS_PER_VIEW = 15_360  # 240 tokens x 64 features == 60 x 256
MAX_TOKENS_PER_VIEW = 240
MAX_FEATURES_PER_TOKEN = 256
STATE_DIM = 8  # 7 joint positions [rad] + gripper closedness [0, 1]
ARM_JOINTS = 7
ACTION_DIM = 8  # 7 joint-velocity commands + gripper command
MAX_CANDIDATES = 16
MAX_CHUNK_STEPS = 32
MAX_TASK_TEXT_BYTES = 256
MAX_TASK_EMBEDDING = 1024
SETPOINT_CHANNELS = 8
MAX_SETPOINT_SAMPLES = 1024
REASON_COUNT = 13
MODEL_ID_BYTES = 32
MAX_LATENT_ELEMENTS = MAX_VIEWS * MAX_LATENT_ELEMENTS_PER_VIEW
MAX_CHUNK_ELEMENTS = MAX_CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM
MAX_SETPOINT_ELEMENTS = MAX_SETPOINT_SAMPLES * SETPOINT_CHANNELS
# A stamp may be at most this far ahead of the receiver's CLOCK_MONOTONIC [ns]: more is a clock
# of another kind (wall-clock time.time_ns() is decades ahead), refused as stamp_in_future.
MAX_STAMP_AHEAD_NS = 1_000_000
# The ranges `CandidateBatch::validate` accepts (limits.rs): refused, never clamped, by the daemon.
CHUNK_JOINT_COMMAND_MAX = 1.0  # largest |joint-velocity command| (normalised, 1 = 0.2 rad/step)
CHUNK_GRIPPER_MIN = 0.0  # gripper command range [0 = open, 1 = closed]
CHUNK_GRIPPER_MAX = 1.0
# The plausibility of a measured arm state (daemon/src/planner/intake.rs `check_measured`), for
# `LatentFrame.state` and `RobotState` (shm_types::limits); shm_types/tests/python_layout.rs compares both.
MAX_MEASURED_JOINT_RAD = math.tau  # |joint position| at most one turn [rad]
MEASURED_GRIPPER_SLACK = 0.1  # gripper closedness accepted within [-0.1, 1.1] (sensor noise)
# Largest |RobotState.dq| (RobotState::validate): ~4x the Panda's 2.61 rad/s; a velocity in deg/s is refused.
MAX_MEASURED_JOINT_VELOCITY_RAD_S = 10.0
# Largest |value| `LatentFrame::validate` / `TaskEmbedding::validate` accept (limits.rs): a finite
# 1e30 would tie every candidate's score in the model's f32 sums, so the daemon refuses it.
MAX_LATENT_ABS = 1.0e4  # scaled VAE latents are ~N(0, 1)
MAX_TASK_EMBEDDING_ABS = 1.0e4  # CLIP pooled output, of order 1
# `RobotState.plugin_status` and `last_refusal_code` must be below these (weaver_plugin.h codes).
PLUGIN_STATUS_CODES = 5
# The status of a plugin with nothing to command (NO_STATE): only then may `RobotState.commanded_q` be NaN.
PLUGIN_STATUS_NO_STATE = 4
REFUSAL_CODES = 15

DEFAULT_DOMAIN = "default"
EVENT_SAMPLE_READY = 1  # event id a publisher sends after writing a sample
EVENT_NOTIFIER_DEAD = 254  # event id iceoryx2 emits when it cleans up a dead notifier


class MessageKind(enum.IntEnum):
    """``MessageHeader.kind``: which message a header belongs to."""

    LatentFrame = 1
    TaskEmbedding = 2
    CandidateBatch = 3
    RobotState = 4
    PlanDecision = 5
    Status = 6


class DecisionReason(enum.IntEnum):
    """``PlanDecision.reason``: why the daemon chose what it chose."""

    Best = 0
    FallbackDeadline = 1
    FallbackInvalidInput = 2
    FallbackNoContext = 3
    FallbackLowAdvantage = 4
    FallbackNoTask = 5
    FallbackModelError = 6
    BestDegraded = 7
    FallbackNonFinite = 8
    FallbackReplayedBatch = 9
    FallbackComputeFault = 10
    FallbackShutdown = 11
    FallbackUnplannable = 12


class DaemonState(enum.IntEnum):
    """``Status.state``: the daemon's life-cycle state."""

    Starting = 0
    WaitingForContext = 1
    Ready = 2
    ShuttingDown = 3


class LogState(enum.IntEnum):
    """``Status.log_state``: what the decision log is doing (anything but ``Writing`` or ``Off``
    means decisions are not reaching a file now)."""

    Off = 0
    Writing = 1
    NoFile = 2
    Failed = 3


def monotonic_ns() -> int:
    """Now on CLOCK_MONOTONIC [ns]: the one clock of every weaver process on the host."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class ValidationError(ValueError):
    """A received message failed validation; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


# ----------------------------------------------------------------------------- messages
# ctypes lays out a Structure like a C compiler (natural alignment, no packing), which is what
# #[repr(C)] does; the Rust types have explicit `_pad0` fields and no implicit padding.


class MessageHeader(ctypes.Structure):
    """Common header of every message (24 bytes)."""

    _fields_ = [
        ("magic", c_uint32),  # always MAGIC
        ("schema_version", c_uint16),  # always SCHEMA_VERSION
        ("kind", c_uint16),  # MessageKind
        ("seq", c_uint64),  # per-publisher sequence number, strictly increasing from 1
        ("stamp_ns", c_uint64),  # creation time of the content [ns, CLOCK_MONOTONIC]
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.MessageHeader.v1"

    def fill(self, kind: MessageKind, seq: int, stamp_ns: int) -> None:
        self.magic = MAGIC
        self.schema_version = SCHEMA_VERSION
        self.kind = int(kind)
        self.seq = seq
        self.stamp_ns = stamp_ns

    def validate(self, kind: MessageKind) -> None:
        if self.magic != MAGIC:
            raise ValidationError("header.magic", f"bad magic {self.magic:#010x}")
        if self.schema_version != SCHEMA_VERSION:
            raise ValidationError("header.schema_version", f"unknown version {self.schema_version}")
        if self.kind != int(kind):
            raise ValidationError("header.kind", f"expected {int(kind)}, found {self.kind}")


class LatentFrame(ctypes.Structure):
    """One camera frame as world-model latents plus the robot state at capture."""

    _fields_ = [
        ("header", MessageHeader),  # stamp_ns = capture time [ns]
        ("trial_id", c_uint64),  # trial (episode); a change starts a new context in the daemon
        ("n_views", c_uint32),  # 1 ..= MAX_VIEWS
        ("tokens_per_view", c_uint32),  # 240 (spatial_size 2) or 60 (spatial_size 4)
        ("features_per_token", c_uint32),  # 64 or 256
        ("_pad0", c_uint32),
        ("state", c_float * STATE_DIM),  # [7] joint positions [rad], gripper closedness
        # [views][tokens][features] flattened with the actual counts; the rest unused (zero)
        ("latents", c_float * MAX_LATENT_ELEMENTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.LatentFrame.v2"


class TaskEmbedding(ctypes.Structure):
    """The current instruction and its text embedding."""

    _fields_ = [
        ("header", MessageHeader),
        ("instruction_id", c_uint64),  # caller-chosen id; batches name the one they were sampled for
        ("text_len", c_uint32),  # valid bytes of text, <= MAX_TASK_TEXT_BYTES
        ("embedding_len", c_uint32),  # valid elements of embedding, 1 ..= MAX_TASK_EMBEDDING
        ("text", c_uint8 * MAX_TASK_TEXT_BYTES),  # UTF-8
        ("embedding", c_float * MAX_TASK_EMBEDDING),  # [embedding_len], unitless
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.TaskEmbedding.v1"


class CandidateBatch(ctypes.Structure):
    """B candidate action chunks from the policy, with the deadline for the answer."""

    _fields_ = [
        ("header", MessageHeader),  # stamp_ns = when the policy produced it [ns]
        ("frame_seq", c_uint64),  # header.seq of the LatentFrame the policy was conditioned on
        ("deadline_ns", c_uint64),  # absolute deadline for the decision [ns, CLOCK_MONOTONIC]
        ("instruction_id", c_uint64),  # see TaskEmbedding
        ("n_candidates", c_uint32),  # 1 ..= MAX_CANDIDATES; candidate 0 is the fallback
        ("n_steps", c_uint32),  # 15 Hz control steps per candidate, 1 ..= MAX_CHUNK_STEPS
        # [MAX_CANDIDATES][MAX_CHUNK_STEPS][ACTION_DIM]: 7 normalised joint-velocity commands
        # in [-1, 1] (1 = 0.2 rad per step) then the gripper command (>= 0.5 closes)
        ("chunks", c_float * MAX_CHUNK_ELEMENTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.CandidateBatch.v1"


class RobotState(ctypes.Structure):
    """Measured state of the arm, published by the control-loop plugin."""

    _fields_ = [
        ("header", MessageHeader),  # stamp_ns = measurement time [ns]
        ("q", c_double * ARM_JOINTS),  # [rad]
        ("dq", c_double * ARM_JOINTS),  # [rad/s]
        ("gripper", c_double),  # measured closedness [0 = open, 1 = closed]
        ("commanded_gripper", c_double),  # closedness the plugin commands (next trajectory's start)
        ("plugin_status", c_uint32),
        ("last_refusal_code", c_uint32),  # adapters::safety::RefusalReason, 0 = none
        ("active_decision_seq", c_uint64),  # decision being executed, 0 = holding
        ("last_refused_decision_seq", c_uint64),  # 0 = none
        ("refusals", c_uint64),  # decisions refused since the plugin opened
        # Joints the loop commands [rad] (latest setpoint, or the hold it will command): what the
        # daemon plans from at rest; NaN only with PLUGIN_STATUS_NO_STATE.
        ("commanded_q", c_double * ARM_JOINTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.RobotState.v4"


class SetpointTrajectory(ctypes.Structure):
    """Dense joint-position setpoints sampled every period_ns from activation_ns."""

    _fields_ = [
        ("activation_ns", c_uint64),  # time of sample 0 [ns, CLOCK_MONOTONIC]
        ("period_ns", c_uint64),  # sample period [ns]
        ("n_samples", c_uint32),  # valid samples, <= MAX_SETPOINT_SAMPLES
        ("_pad0", c_uint32),
        ("positions", c_double * MAX_SETPOINT_ELEMENTS),  # [samples][8]: 7 joints [rad], gripper
        ("velocities", c_double * MAX_SETPOINT_ELEMENTS),  # [samples][8]: [rad/s], gripper [1/s]
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.SetpointTrajectory.v1"

    def position(self, k: int) -> list[float]:
        """Sample k's positions [SETPOINT_CHANNELS]."""
        return list(self.positions[k * SETPOINT_CHANNELS : (k + 1) * SETPOINT_CHANNELS])

    def velocity(self, k: int) -> list[float]:
        """Sample k's velocities [SETPOINT_CHANNELS]."""
        return list(self.velocities[k * SETPOINT_CHANNELS : (k + 1) * SETPOINT_CHANNELS])


class PlanDecision(ctypes.Structure):
    """The daemon's decision for one CandidateBatch, with the setpoints to execute."""

    _fields_ = [
        ("header", MessageHeader),  # stamp_ns = publication time [ns]
        ("batch_seq", c_uint64),  # header.seq of the batch this answers
        ("frame_seq", c_uint64),  # newest frame of the context used (0 if none)
        ("deadline_ns", c_uint64),  # the batch's deadline [ns]
        ("received_ns", c_uint64),  # batch taken from shared memory [ns]
        ("compute_start_ns", c_uint64),  # [ns], 0 if imagination never ran
        ("compute_end_ns", c_uint64),  # [ns], 0 if it did not finish in time
        ("published_ns", c_uint64),  # handed to iceoryx2 [ns]
        ("noise_seed", c_uint64),  # seed of the sampler's noise (replay input)
        ("chosen_index", c_uint32),  # chosen candidate (0 for every fallback)
        ("reason", c_uint32),  # DecisionReason
        ("n_candidates", c_uint32),  # candidates in the batch
        ("evaluated_candidates", c_uint32),  # candidates actually imagined
        ("denoise_steps", c_uint32),  # Euler steps actually used
        ("horizon_frames", c_uint32),  # imagined frames h
        ("model_id", c_uint8 * MODEL_ID_BYTES),  # SHA-256 of weights and config
        ("advantages", c_float * MAX_CANDIDATES),  # valid [evaluated_candidates]
        ("trajectory", SetpointTrajectory),
    ]

    @staticmethod
    def type_name() -> str:
        return "weaver.PlanDecision.v3"

    def reason_enum(self) -> Optional[DecisionReason]:
        """The decoded reason, None for an unknown wire value."""
        try:
            return DecisionReason(self.reason)
        except ValueError:
            return None

    def validate(self) -> None:
        """The checks of ``PlanDecision::validate`` (shm_types/src/decision.rs), in its order:
        header, reason, counts, finite advantages, then the trajectory (capacity, a period for
        any samples, finite positions and velocities). ValidationError names the field."""
        self.header.validate(MessageKind.PlanDecision)
        if self.reason_enum() is None:
            raise ValidationError("reason", f"unknown value {self.reason}")
        if not 1 <= self.n_candidates <= MAX_CANDIDATES:
            raise ValidationError("n_candidates", f"{self.n_candidates} not in 1..={MAX_CANDIDATES}")
        if self.evaluated_candidates > self.n_candidates:
            raise ValidationError(
                "evaluated_candidates", f"{self.evaluated_candidates} > n_candidates {self.n_candidates}"
            )
        if self.chosen_index >= self.n_candidates:
            raise ValidationError("chosen_index", "out of range")
        _check_finite_field("advantages", np.ctypeslib.as_array(self.advantages)[: self.evaluated_candidates])
        t = self.trajectory
        if t.n_samples > MAX_SETPOINT_SAMPLES:
            raise ValidationError("trajectory.n_samples", "over capacity")
        if t.n_samples > 0 and t.period_ns == 0:
            raise ValidationError("trajectory.period_ns", f"0 with {t.n_samples} samples")
        n = t.n_samples * SETPOINT_CHANNELS
        _check_finite_field("trajectory.positions", np.ctypeslib.as_array(t.positions)[:n])
        _check_finite_field("trajectory.velocities", np.ctypeslib.as_array(t.velocities)[:n])


def _check_bounded(what: str, data: bytes | memoryview, max_abs: float) -> None:
    """ValueError naming the first flat index of the float32 `data` that is NaN, infinite or
    beyond ``max_abs`` in magnitude: the daemon refuses the whole message for it."""
    values = np.frombuffer(data, dtype=np.float32)
    bad = np.flatnonzero(~(np.abs(values) <= max_abs))
    if bad.size:
        index = int(bad[0])
        value = float(values[index])
        if not math.isfinite(value):
            raise ValueError(f"{what}: flat index {index} is NaN or infinite")
        raise ValueError(f"{what}: flat index {index} is {value}, beyond +-{max_abs}; the daemon refuses it")


def _check_finite_field(field: str, values: NDArray[np.floating]) -> None:
    """ValidationError naming `field` and the first non-finite index of `values`."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ValidationError(field, f"index {int(bad[0])} is NaN or infinite")


class Status(ctypes.Structure):
    """The daemon's periodic health report: state and counters since start."""

    _fields_ = [
        ("header", MessageHeader),
        ("state", c_uint32),  # DaemonState
        ("log_state", c_uint32),  # LogState
        ("started_ns", c_uint64),  # [ns]
        ("frames_received", c_uint64),
        ("frames_rejected", c_uint64),
        ("batches_received", c_uint64),
        ("batches_rejected", c_uint64),
        ("tasks_received", c_uint64),
        ("robot_states_received", c_uint64),
        ("robot_states_rejected", c_uint64),
        ("decisions_published", c_uint64),
        ("decisions_late", c_uint64),
        ("late_results", c_uint64),
        ("log_records_dropped", c_uint64),  # records the logger lost: queue full or I/O failure
        ("decisions_by_reason", c_uint64 * REASON_COUNT),  # per DecisionReason
        ("last_compute_ns", c_uint64),  # [ns]
        ("last_latency_ns", c_uint64),  # receive-to-publish [ns]
        ("compute_faults", c_uint64),  # panics caught on the compute thread
        ("last_fault_ns", c_uint64),  # when the last one was caught [ns]
        ("decisions_self_refused", c_uint64),  # own decisions that failed trajectory validation
        ("send_failures", c_uint64),  # decisions/status not loaned or sent
        ("receive_errors", c_uint64),  # input receive errors
        ("tasks_rejected", c_uint64),  # v4: task embeddings refused
        ("batches_missed", c_uint64),  # v4: batch sequence numbers skipped (never answered)
        ("replans", c_uint64),  # v4: planned at rest from the plugin's commanded state (nothing of ours executed)
        ("late_activations", c_uint64),  # v4: published < one tick before activation
        ("reserve_publish_ns", c_uint64),  # v4: deadline reserve, publication part [ns]
        ("reserve_wake_ns", c_uint64),  # v4: deadline reserve, wake part [ns]
        ("decisions_unplannable", c_uint64),  # v4: model choices not plannable (held instead)
        ("decisions_robot_state_too_old", c_uint64),  # v4: built while the robot state was too old
        ("chunks_shortened", c_uint64),  # v5: published chunks with trailing targets dropped
        ("chunks_braked", c_uint64),  # v5: published chunks a brake ended
        ("last_activation_pushed_ns", c_uint64),  # v5: last activation moved past the earliest [ns]
    ]

    def validate(self) -> None:
        """Status::validate: the header, and a known ``state`` and ``log_state``
        (ValidationError names the field)."""
        self.header.validate(MessageKind.Status)
        for field, enum_type in (("state", DaemonState), ("log_state", LogState)):
            value = getattr(self, field)
            if value not in enum_type._value2member_map_:
                raise ValidationError(field, f"unknown value {value}")

    @staticmethod
    def type_name() -> str:
        return "weaver.Status.v5"


WIRE_TYPES = [
    MessageHeader,
    LatentFrame,
    TaskEmbedding,
    CandidateBatch,
    RobotState,
    SetpointTrajectory,
    PlanDecision,
    Status,
]

# ----------------------------------------------------------------------------- services


@dataclass(frozen=True)
class StreamQos:
    """Quality of service of one stream; mirrors ``shm_types::services::StreamQos``."""

    # One publisher per stream: iceoryx2 0.10's subscriber reads its lowest connection first, so a
    # second publisher that kept its queue full was the only one the daemon read (PublisherTaken).
    max_publishers: int = 1
    max_subscribers: int = 4
    max_nodes: int = 10
    subscriber_buffer: int = 1  # samples per subscriber; the oldest is dropped on overflow
    history: int = 0  # samples a late-joining subscriber receives


class Stream(enum.Enum):
    """The data streams: (service suffix, payload type, QoS)."""

    Frames = ("frames", LatentFrame, StreamQos(subscriber_buffer=4, history=1))
    Task = ("task", TaskEmbedding, StreamQos(history=1))
    Batches = ("batches", CandidateBatch, StreamQos(subscriber_buffer=16))
    RobotState = ("robot_state", RobotState, StreamQos(history=1))
    # Only the daemon may publish decisions (a second publisher is refused, as on every stream).
    Decisions = ("decisions", PlanDecision, StreamQos(subscriber_buffer=16))
    Status = ("status", Status, StreamQos(history=1))

    @property
    def suffix(self) -> str:
        return self.value[0]

    @property
    def payload(self) -> Any:
        return self.value[1]

    @property
    def qos(self) -> StreamQos:
        return self.value[2]


class QosMismatch(RuntimeError):
    """An existing data service whose settings are not the stream's QoS (a peer created it first):
    ``max_publishers`` and ``history_size`` must be equal, buffers, subscribers and nodes at least
    the stream's (shm_types::services::QosMismatch)."""

    def __init__(self, stream: Stream, field: str, expected: Optional[int], found: Optional[int]):
        exact = ("max_publishers", "history_size", "notifier_dead_event", "notifier_created_event",
                 "notifier_dropped_event", "deadline_ns")
        must = "exactly" if field in exact else "at least"

        def shown(v: Optional[int]) -> str:
            return "none" if v is None else str(v)

        super().__init__(
            f"{stream.name} service was created by a peer with {field} = {shown(found)}, "
            f"expected {must} {shown(expected)}"
        )
        self.stream, self.field, self.expected, self.found = stream, field, expected, found


def _check_service_qos(stream: Stream, found: Any) -> None:
    qos = stream.qos
    for field, expected, value in (
        ("max_publishers", qos.max_publishers, found.max_publishers),
        ("history_size", qos.history, found.history_size),
    ):
        if value != expected:
            raise QosMismatch(stream, field, expected, value)
    for field, expected, value in (
        ("max_subscribers", qos.max_subscribers, found.max_subscribers),
        ("max_nodes", qos.max_nodes, found.max_nodes),
        ("subscriber_max_buffer_size", qos.subscriber_buffer, found.subscriber_max_buffer_size),
    ):
        if value < expected:
            raise QosMismatch(stream, field, expected, value)


# How long a publisher port held by another process is asked for again before PublisherTaken: a
# crashed predecessor's exit and cleanup complete meanwhile (shm_types PUBLISHER_TAKEOVER_WAIT).
PUBLISHER_TAKEOVER_WAIT_S = 1.0


class PublisherTaken(RuntimeError):
    """The stream's one publisher port is held by another live process
    (shm_types::ipc_checks::PublisherTaken): each stream admits one publisher process. A crashed
    holder is cleaned up first, so a restarted peer gets the port."""

    def __init__(self, stream: Stream):
        super().__init__(
            f"{stream.name} stream already has its one publisher: each stream admits one publisher "
            "process; stop the other one (a crashed one is cleaned up when the next process opens the stream)"
        )
        self.stream = stream


def _create_publisher(node: Any, service: Any, stream: Stream) -> Any:
    end = time.monotonic() + PUBLISHER_TAKEOVER_WAIT_S
    while True:
        try:
            return service.publisher_builder().create()
        except iox2.PublisherCreateError as e:
            if "ExceedsMaxSupportedPublishers" not in repr(e):
                raise
            if time.monotonic() >= end:
                raise PublisherTaken(stream) from None
            # The holder may be a dead peer whose cleanup another process is still running.
            node.blocking_cleanup_dead_nodes(iox2.Duration.from_millis(50))
            time.sleep(0.02)


# The wake-up event services' settings (shm_types::services EVENT_MAX_*).
EVENT_MAX_NOTIFIERS = 4
EVENT_MAX_LISTENERS = 4
EVENT_MAX_NODES = 10


def _check_event_qos(stream: Stream, found: Any) -> None:
    def shown(event_id: Any) -> Optional[int]:
        return None if event_id is None else event_id.as_value

    deadline_ns = None if found.deadline is None else found.deadline.as_nanos()
    for field, expected, value in (
        ("notifier_dead_event", EVENT_NOTIFIER_DEAD, shown(found.notifier_dead_event)),
        ("notifier_created_event", None, shown(found.notifier_created_event)),
        ("notifier_dropped_event", None, shown(found.notifier_dropped_event)),
        ("deadline_ns", None, deadline_ns),
    ):
        if value != expected:
            raise QosMismatch(stream, field, expected, value)
    for field, expected, value in (
        ("max_notifiers", EVENT_MAX_NOTIFIERS, found.max_notifiers),
        ("max_listeners", EVENT_MAX_LISTENERS, found.max_listeners),
        ("max_nodes", EVENT_MAX_NODES, found.max_nodes),
        ("event_id_max_value", max(EVENT_SAMPLE_READY, EVENT_NOTIFIER_DEAD), found.event_id_max_value),
    ):
        if value < expected:
            raise QosMismatch(stream, field, expected, value)


def _retry(what: str, build: Any) -> Any:
    # A concurrent cleanup of a dead peer can make one open_or_create fail transiently.
    last: Optional[Exception] = None
    for _ in range(20):
        try:
            return build()
        except Exception as e:  # noqa: BLE001 - iceoryx2 raises several error types
            last = e
            time.sleep(0.01)
    raise RuntimeError(f"{what}: {last!r}")


class WeaverIpc:
    """Config, service names and QoS of one domain, as ``shm_types::services::WeaverIpc``."""

    def __init__(self, domain: str = DEFAULT_DOMAIN, root: Optional[Union[str, os.PathLike]] = None):
        """`root`: the deployment's iceoryx2 root directory (weaverd's ``[ipc] root``; ``None`` =
        iceoryx2's ``/tmp/iceoryx2/``). Every peer of a deployment must use the same root, or it
        sees no services at all. Like ``WeaverIpc::with_root``: absolute, UTF-8, a trailing ``/``
        is added; the daemon creates the directory and sets its mode, peers only use it."""
        valid = (
            0 < len(domain) <= 64
            and domain.isascii()
            and all(c.isalnum() or c in "-_" for c in domain)
        )
        if not valid:
            raise ValueError(f"domain {domain!r} must be 1..=64 of [A-Za-z0-9_-]")
        self.domain = domain
        self.prefix = f"weaver_{domain}_"
        # Explicit config, never looked up relative to the working directory.
        self.config = iox2.config.default()
        self.config.global_cfg.prefix = iox2.FileName.new(self.prefix)
        self.root: Optional[str] = None
        if root is not None:
            text = os.fspath(root)
            if not os.path.isabs(text):
                raise ValueError(f"root {text!r} must be an absolute path (as weaverd's ipc.root)")
            self.root = text if text.endswith("/") else text + "/"
            self.config.global_cfg.root_path = iox2.Path.new(self.root)

    def data_name(self, stream: Stream) -> str:
        return f"weaver/{self.domain}/{stream.suffix}"

    def event_name(self, stream: Stream) -> str:
        return f"weaver/{self.domain}/{stream.suffix}/event"

    def node(self, name: str) -> Any:
        return (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(name))
            .config(self.config)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )

    def data_service(self, node: Any, stream: Stream) -> Any:
        """Opens (or creates, with the stream's QoS) the data service of `stream`. A service a
        peer created first with other settings is refused with a QosMismatch, as in Rust
        (`WeaverIpc::data_service`): iceoryx2 would open it whenever its limits are at least ours."""
        qos = stream.qos
        service = _retry(
            self.data_name(stream),
            lambda: node.service_builder(iox2.ServiceName.new(self.data_name(stream)))
            .publish_subscribe(stream.payload)
            .max_publishers(qos.max_publishers)
            .max_subscribers(qos.max_subscribers)
            .max_nodes(qos.max_nodes)
            .subscriber_max_buffer_size(qos.subscriber_buffer)
            .subscriber_max_borrowed_samples(1)
            .history_size(qos.history)
            .enable_safe_overflow(True)
            .open_or_create(),
        )
        _check_service_qos(stream, service.static_config)
        return service

    def event_service(self, node: Any, stream: Stream) -> Any:
        """Opens (or creates) the wake-up event service of `stream`; one a peer created first with
        other settings is refused with a QosMismatch (shm_types::ipc_checks::check_event_qos):
        iceoryx2 checks on open only what the builder sets, and a deadline makes every notify fail
        with MissedDeadline after that much silence."""
        service = _retry(
            self.event_name(stream),
            lambda: node.service_builder(iox2.ServiceName.new(self.event_name(stream)))
            .event()
            .max_notifiers(EVENT_MAX_NOTIFIERS)
            .max_listeners(EVENT_MAX_LISTENERS)
            .max_nodes(EVENT_MAX_NODES)
            .notifier_dead_event(iox2.EventId.new(EVENT_NOTIFIER_DEAD))
            .open_or_create(),
        )
        _check_event_qos(stream, service.static_config)
        return service


# ----------------------------------------------------------------------------- client


def _as_float32_bytes(values: Any, count: int, what: str) -> bytes | memoryview:
    """`values` as `count` native float32s: a numpy array or float32 buffer without copying."""
    try:
        view = memoryview(values)
        if view.format == "f" and view.c_contiguous:
            if view.nbytes != 4 * count:
                raise ValueError(f"{what}: expected {count} float32 values, got {view.nbytes // 4}")
            return view.cast("B")
    except TypeError:
        pass  # not a buffer: a sequence
    try:
        import numpy as np  # optional

        arr = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
        if arr.size != count:
            raise ValueError(f"{what}: expected {count} values, got {arr.size}")
        return arr.tobytes()
    except ImportError:
        flat = list(values)
        if len(flat) != count:
            raise ValueError(f"{what}: expected {count} values, got {len(flat)}")
        return bytes((c_float * count)(*flat))


def _wire_uint(value: Any, what: str, bits: int = 64) -> int:
    """`value` as a wire integer field (u64, or u32 with ``bits=32``). ctypes would wrap a negative
    or too large int silently (-1 becomes 2^64 - 1) and raise on a float only inside the loaned
    sample's fill, after the sequence number was taken: check up front instead."""
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{what} must be an integer, got {type(value).__name__} {value!r}") from None
    if not 0 <= v < 1 << bits:
        raise ValueError(f"{what} = {v}: must be within [0, 2^{bits})")
    return v


def _stamp(stamp_ns: Optional[int]) -> int:
    """The message's stamp [ns, CLOCK_MONOTONIC]: `stamp_ns` checked, or now. A stamp further
    ahead of this host's CLOCK_MONOTONIC than the daemon allows is refused here (ValueError):
    the daemon would refuse every such message as stamp_in_future."""
    if stamp_ns is None:
        return monotonic_ns()
    stamp = _wire_uint(stamp_ns, "stamp_ns")
    ahead = stamp - monotonic_ns()
    if ahead > MAX_STAMP_AHEAD_NS:
        raise ValueError(
            f"stamp_ns is {ahead / 1e9:.3f} s ahead of CLOCK_MONOTONIC: stamps are absolute "
            "CLOCK_MONOTONIC ns (time.monotonic_ns()), not wall-clock time"
        )
    return stamp


def _check_deadline(deadline_ns: int, stamp: int) -> None:
    """A batch's deadline is an absolute CLOCK_MONOTONIC time after its stamp: the daemon answers
    one in the past at once with candidate 0, so a budget such as 600_000_000 passed as the
    deadline of a batch stamped now would execute candidate 0 for every batch."""
    if deadline_ns <= stamp:
        raise ValueError(
            f"deadline_ns {deadline_ns} is not after the batch's stamp {stamp}: deadlines are "
            "absolute CLOCK_MONOTONIC ns (stamp + budget), not a budget"
        )


def _check_shape(values: Any, expected: tuple[int, ...], what: str) -> None:
    """With explicit counts, an array with a shape must have exactly the counts' shape: a
    (n_steps, n_candidates, 8) array has the right element total and would go on the wire
    scrambled (candidate 0 made of alternating candidates' steps). A flat 1-D buffer is taken as
    it is."""
    shape = getattr(values, "shape", None)
    if shape is None and isinstance(values, (list, tuple)):
        try:
            import numpy as np  # optional

            shape = np.shape(values)
        except (ImportError, ValueError):
            shape = None  # ragged: the element count check decides
    if shape is not None and len(shape) > 1 and tuple(int(n) for n in shape) != expected:
        raise ValueError(f"{what}: shape {tuple(shape)}, the counts give {expected} (or pass a flat buffer)")


WAIT_SLICE_S = 0.1  # longest single blocking wait [s]: signals (Ctrl-C) are handled between slices


def _wait_deadline(timeout_s: Optional[float]) -> Optional[float]:
    """The ``time.monotonic()`` deadline of a wait of `timeout_s` [s]; None (wait forever) for a
    `timeout_s` of None or infinity."""
    if timeout_s is None or timeout_s == math.inf:
        return None
    if math.isnan(timeout_s):
        raise ValueError("timeout_s is NaN")
    return time.monotonic() + timeout_s


def _flatten_nested_chunks(chunks: Any) -> tuple[list[float], int, int]:
    """Nested ``[n_candidates][n_steps][ACTION_DIM]`` sequences as one flat list and both counts.

    Every candidate must have candidate 0's step count and every step ACTION_DIM values: only the
    total would otherwise be checked, and a ragged batch would go on the wire misaligned (one
    candidate's steps shifted into the next)."""
    n_candidates = len(chunks)
    if n_candidates == 0:
        raise ValueError("chunks: no candidates (empty list)")
    n_steps = len(chunks[0])
    if n_steps == 0:
        raise ValueError("chunks[0]: no steps")
    flat: list[float] = []
    for c, cand in enumerate(chunks):
        if len(cand) != n_steps:
            raise ValueError(f"chunks[{c}]: {len(cand)} steps, candidate 0 has {n_steps}")
        for s, step in enumerate(cand):
            if len(step) != ACTION_DIM:
                raise ValueError(
                    f"chunks[{c}][{s}] (candidate {c}, step {s}): {len(step)} values, expected {ACTION_DIM}"
                )
            flat.extend(step)
    return flat, n_candidates, n_steps


def _check_chunk_ranges(values: NDArray[np.float32]) -> None:
    """`values` ``[n_candidates, n_steps, ACTION_DIM]`` within the ranges CandidateBatch::validate
    accepts, else ValueError naming the first offending element (NaN is refused too)."""
    ok = np.empty(values.shape, dtype=bool)
    ok[..., :ARM_JOINTS] = np.abs(values[..., :ARM_JOINTS]) <= CHUNK_JOINT_COMMAND_MAX
    grip = values[..., ARM_JOINTS:]
    ok[..., ARM_JOINTS:] = (grip >= CHUNK_GRIPPER_MIN) & (grip <= CHUNK_GRIPPER_MAX)
    if ok.all():
        return
    i = int(np.argmin(ok.reshape(-1)))  # the first False
    c, s, k = (int(x) for x in np.unravel_index(i, values.shape))
    if k < ARM_JOINTS:
        rule = f"joint command must be finite and within [-{CHUNK_JOINT_COMMAND_MAX}, {CHUNK_JOINT_COMMAND_MAX}]"
    else:
        rule = f"gripper command must be finite and within [{CHUNK_GRIPPER_MIN}, {CHUNK_GRIPPER_MAX}]"
    raise ValueError(
        f"chunks[{c}, {s}, {k}] (flat index {i}) = {values.reshape(-1)[i]}: the {rule} "
        "(the daemon refuses the batch, not clamps it)"
    )


def _check_measured(joints: Sequence[float], gripper: float, joint_field: str, gripper_field: str) -> None:
    """The daemon's plausibility of a measured state (``check_measured``): every joint within one
    turn [rad], the gripper within MEASURED_GRIPPER_SLACK of [0, 1]; NaN is refused too."""
    for j, q in enumerate(joints):
        if not abs(q) <= MAX_MEASURED_JOINT_RAD:
            raise ValueError(
                f"{joint_field}[{j}] = {q} rad: must be finite and within one turn "
                f"(|q| <= {MAX_MEASURED_JOINT_RAD}); the daemon refuses it"
            )
    if not -MEASURED_GRIPPER_SLACK <= gripper <= 1.0 + MEASURED_GRIPPER_SLACK:
        raise ValueError(
            f"{gripper_field} = {gripper}: gripper closedness must be finite and within "
            f"[{-MEASURED_GRIPPER_SLACK}, {1.0 + MEASURED_GRIPPER_SLACK}]; the daemon refuses it"
        )


class ClientClosed(RuntimeError):
    """The client was closed (`WeaverClient.close`, or the end of its `with` block): its ports are
    gone, so it can neither publish nor receive."""

    def __init__(self) -> None:
        super().__init__("this WeaverClient is closed: its ports were released; open a new client")


class _Output:
    """A publisher and its wake-up notifier."""

    def __init__(self, ipc: WeaverIpc, node: Any, stream: Stream):
        self.stream = stream
        self.service = ipc.data_service(node, stream)
        self.events = ipc.event_service(node, stream)
        self.publisher = _create_publisher(node, self.service, stream)
        self.notifier = (
            self.events.notifier_builder().default_event_id(iox2.EventId.new(EVENT_SAMPLE_READY)).create()
        )
        self.seq = 0
        # Two threads publishing on one stream would read the same seq (the daemon refuses the
        # second as a replay) and share the one loaned sample.
        self._lock = threading.Lock()
        self._closed = False
        self._deleted = False

    def publish(self, fill: Any) -> int:
        """Loans a zeroed sample, lets `fill(msg, seq)` write it in place, sends and notifies.
        `seq` counts sent samples only: a fill that raises drops its sample unsent."""
        with self._lock:
            if self._closed:
                raise ClientClosed()
            seq = self.seq + 1
            sample = self.publisher.loan_uninit()
            size = ctypes.sizeof(self.stream.payload)
            ctypes.memset(sample.payload_ptr, 0, size)
            fill(sample.payload().contents, seq)
            sample.assume_init().send()
            self.seq = seq
            self.notifier.notify()
            return seq

    def close(self) -> None:
        # Set before the lock is taken: a publisher looping on the lock sees it at its next
        # turn instead of winning the (unfair) lock again and again.
        self._closed = True
        with self._lock:
            if not self._deleted:
                self._deleted = True
                self.notifier.delete()
                self.publisher.delete()


class _Input:
    """A subscriber and the listener of its wake-up events."""

    def __init__(self, ipc: WeaverIpc, node: Any, stream: Stream):
        self.stream = stream
        self.service = ipc.data_service(node, stream)
        self.events = ipc.event_service(node, stream)
        self.subscriber = self.service.subscriber_builder().create()
        self.listener = self.events.listener_builder().create()
        # One sample may be borrowed at a time (subscriber_max_borrowed_samples is 1): a second
        # thread's receive between another's receive and delete would fail.
        self._lock = threading.Lock()
        self._closed = False
        self._deleted = False

    def try_receive(self) -> Any:
        with self._lock:
            if self._closed:
                raise ClientClosed()
            sample = self.subscriber.receive()
            if sample is None:
                return None
            out = self.stream.payload()
            ctypes.memmove(ctypes.byref(out), sample.payload_ptr, ctypes.sizeof(out))
            sample.delete()  # return the chunk now: subscriber_max_borrowed_samples is 1
            return out

    def close(self) -> None:
        # Set before the lock is taken: a receive waiting slice after slice re-takes the lock
        # within microseconds, and `threading.Lock` is not fair, so close could lose to it for
        # any number of slices; the waiter sees the flag at its next slice and gives up.
        self._closed = True
        with self._lock:
            if not self._deleted:
                self._deleted = True
                self.listener.delete()
                self.subscriber.delete()

    def receive(self, timeout_s: Optional[float]) -> Any:
        """The next message (a copy), or None after `timeout_s` seconds (None or infinity: wait
        until one arrives). Blocks in slices of at most WAIT_SLICE_S, never spins."""
        deadline = _wait_deadline(timeout_s)
        while True:
            msg = self.try_receive()
            if msg is not None:
                return msg
            slice_s = WAIT_SLICE_S
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                slice_s = min(slice_s, left)
            self._wait_once(slice_s)

    def _wait_once(self, slice_s: float) -> None:
        # Events only wake us; the data is always read from the subscriber. Under the lock, so a
        # close from another thread waits for this slice instead of deleting the listener under it.
        with self._lock:
            if self._closed:
                raise ClientClosed()
            try:
                self.listener.timed_wait(iox2.Duration.from_millis(max(1, int(slice_s * 1000))))
            except iox2.ListenerWaitError as e:
                # A signal interrupted the wait (EINTR), which iceoryx2 raises as an error. Python's
                # own handler has run already (SIGINT: KeyboardInterrupt at the next bytecode, i.e.
                # the next loop turn), so it is a spurious wake-up, as for the syscall underneath.
                if "InterruptSignal" not in repr(e):
                    raise


class WeaverClient:
    """One Python peer of the daemon: publishes inputs, receives decisions and status.

    Sequence numbers are per stream, starting at 1; ``stamp_ns`` defaults to now on
    CLOCK_MONOTONIC.
    """

    def __init__(
        self,
        domain: str = DEFAULT_DOMAIN,
        node_name: str = "weaver_py",
        keep_signal_handlers: bool = True,
        root: Optional[Union[str, os.PathLike]] = None,
    ):
        # iceoryx2's own SIGINT/SIGTERM handlers swallow the signals once installed (Ctrl-C would
        # no longer stop the process); 0.10's Python binding installs them on the first
        # `Node.wait` (measured; this client never calls it; the iceoryx2 notes measured the Rust
        # crate installing them at the first shared-memory creation). Remember Python's handlers
        # and put them back after every port creation, so that no version can take them.
        self._signal_handlers = {}
        if keep_signal_handlers and threading.current_thread() is threading.main_thread():
            self._signal_handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        self.ipc = WeaverIpc(domain, root)
        self.node = self.ipc.node(node_name)
        self._outputs: dict[Stream, _Output] = {}
        self._inputs: dict[Stream, _Input] = {}
        # Ports are created on first use: two threads' first publish on a stream would otherwise
        # both create its publisher, and the second be refused it (PublisherTaken) by the first.
        self._ports_lock = threading.Lock()
        self._closed = False
        self._restore_signal_handlers()

    def close(self) -> None:
        """Releases every port of this client now (idempotent), rather than when the object is
        collected: a stream's one publisher port is then free for the next client, in this
        process or another. Any later call on the client raises ClientClosed. Safe from any
        thread; a receive in progress ends with ClientClosed after its current wait slice."""
        with self._ports_lock:
            self._closed = True
            ports: list[Union[_Output, _Input]] = [*self._outputs.values(), *self._inputs.values()]
            self._outputs.clear()
            self._inputs.clear()
        for port in ports:
            port.close()

    def __enter__(self) -> "WeaverClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _restore_signal_handlers(self) -> None:
        # Python sets handlers from the main thread only (ValueError elsewhere): a port a worker
        # thread opens first is put back by the main thread's next port, if any.
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, handler in self._signal_handlers.items():
            if handler is not None:
                signal.signal(sig, handler)

    def output(self, stream: Stream) -> _Output:
        with self._ports_lock:
            if self._closed:
                raise ClientClosed()
            if stream not in self._outputs:
                self._outputs[stream] = _Output(self.ipc, self.node, stream)
                self._restore_signal_handlers()
            return self._outputs[stream]

    def input(self, stream: Stream) -> _Input:
        with self._ports_lock:
            if self._closed:
                raise ClientClosed()
            if stream not in self._inputs:
                self._inputs[stream] = _Input(self.ipc, self.node, stream)
                self._restore_signal_handlers()
            return self._inputs[stream]

    def publish_frame(
        self,
        latents: Any,
        state: Sequence[float],
        n_views: int,
        tokens_per_view: int,
        features_per_token: int,
        stamp_ns: Optional[int] = None,
        trial_id: int = 0,
    ) -> int:
        """Publishes a LatentFrame; `latents` holds [n_views][tokens][features] float32 values.

        ``trial_id`` marks the trial (episode): a frame with a new id starts a fresh context
        (memory, history, executed actions) in the daemon.

        ``state``: 7 joint positions [rad], each within one turn, then the gripper closedness,
        within 0.1 of [0, 1] (the daemon's plausibility rule); ``latents`` finite and within
        +-MAX_LATENT_ABS (1e4). ValueError otherwise, before anything is sent.

        Returns the frame's sequence number (batches refer to it as ``frame_seq``).
        """
        n_views = _wire_uint(n_views, "n_views", 32)
        tokens_per_view = _wire_uint(tokens_per_view, "tokens_per_view", 32)
        features_per_token = _wire_uint(features_per_token, "features_per_token", 32)
        trial_id = _wire_uint(trial_id, "trial_id")
        if not 1 <= n_views <= MAX_VIEWS:
            raise ValueError(f"n_views {n_views} not in 1..={MAX_VIEWS}")
        if not 1 <= tokens_per_view <= MAX_TOKENS_PER_VIEW:
            raise ValueError(f"tokens_per_view {tokens_per_view} not in 1..={MAX_TOKENS_PER_VIEW}")
        if not 1 <= features_per_token <= MAX_FEATURES_PER_TOKEN:
            raise ValueError(f"features_per_token {features_per_token} not in 1..={MAX_FEATURES_PER_TOKEN}")
        if tokens_per_view * features_per_token > MAX_LATENT_ELEMENTS_PER_VIEW:
            raise ValueError("tokens_per_view * features_per_token exceeds the per-view capacity")
        if len(state) != STATE_DIM:
            raise ValueError(f"state must have {STATE_DIM} values")
        # The wire holds float32: check the values the daemon will read.
        state32 = [float(x) for x in np.asarray([float(x) for x in state], dtype=np.float32)]
        _check_measured(state32[:ARM_JOINTS], state32[ARM_JOINTS], "state", f"state[{ARM_JOINTS}]")
        count = n_views * tokens_per_view * features_per_token
        _check_shape(latents, (n_views, tokens_per_view, features_per_token), "latents")
        data = _as_float32_bytes(latents, count, "latents")
        _check_bounded("latents", data, MAX_LATENT_ABS)
        stamp = _stamp(stamp_ns)

        def fill(m: LatentFrame, seq: int) -> None:
            m.header.fill(MessageKind.LatentFrame, seq, stamp)
            m.trial_id = trial_id
            m.n_views, m.tokens_per_view, m.features_per_token = n_views, tokens_per_view, features_per_token
            m.state[:] = state32
            ctypes.memmove(ctypes.addressof(m.latents), bytes(data), 4 * count)

        return self.output(Stream.Frames).publish(fill)

    def publish_task(
        self, instruction_id: int, text: str, embedding: Any, stamp_ns: Optional[int] = None
    ) -> int:
        """Publishes a TaskEmbedding (UTF-8 text <= 256 bytes, embedding <= 1024 float32).

        Every embedding value finite and within +-MAX_TASK_EMBEDDING_ABS (1e4): ValueError
        otherwise, before anything is sent (the daemon would refuse the task and keep the old one).
        """
        instruction_id = _wire_uint(instruction_id, "instruction_id")
        raw = text.encode("utf-8")
        if len(raw) > MAX_TASK_TEXT_BYTES:
            raise ValueError(f"text is {len(raw)} UTF-8 bytes, at most {MAX_TASK_TEXT_BYTES}")
        n = len(embedding)
        if not 1 <= n <= MAX_TASK_EMBEDDING:
            raise ValueError(f"embedding length {n} not in 1..={MAX_TASK_EMBEDDING}")
        data = _as_float32_bytes(embedding, n, "embedding")
        _check_bounded("embedding", data, MAX_TASK_EMBEDDING_ABS)
        stamp = _stamp(stamp_ns)

        def fill(m: TaskEmbedding, seq: int) -> None:
            m.header.fill(MessageKind.TaskEmbedding, seq, stamp)
            m.instruction_id = instruction_id
            m.text_len, m.embedding_len = len(raw), n
            ctypes.memmove(ctypes.addressof(m.text), raw, len(raw))
            ctypes.memmove(ctypes.addressof(m.embedding), bytes(data), 4 * n)

        return self.output(Stream.Task).publish(fill)

    def publish_batch(
        self,
        chunks: Any,
        frame_seq: int,
        deadline_ns: int,
        instruction_id: int,
        n_candidates: Optional[int] = None,
        n_steps: Optional[int] = None,
        stamp_ns: Optional[int] = None,
    ) -> int:
        """Publishes a CandidateBatch; `chunks` is [n_candidates][n_steps][8] (nested sequences,
        a numpy array, or a flat float32 buffer with both counts given). Joint commands within
        [-CHUNK_JOINT_COMMAND_MAX, CHUNK_JOINT_COMMAND_MAX], the gripper command within
        [CHUNK_GRIPPER_MIN, CHUNK_GRIPPER_MAX] (CandidateBatch::validate's ranges): ValueError
        naming the first element outside, before anything is sent. Returns its seq, which the
        decision's ``batch_seq`` echoes."""
        frame_seq = _wire_uint(frame_seq, "frame_seq")
        deadline_ns = _wire_uint(deadline_ns, "deadline_ns")
        instruction_id = _wire_uint(instruction_id, "instruction_id")
        if n_candidates is not None:
            n_candidates = _wire_uint(n_candidates, "n_candidates", 32)
        if n_steps is not None:
            n_steps = _wire_uint(n_steps, "n_steps", 32)
        if n_candidates is None or n_steps is None:
            given = (n_candidates, n_steps)
            shape = getattr(chunks, "shape", None)
            if shape is None:
                chunks, n_candidates, n_steps = _flatten_nested_chunks(chunks)
            else:
                if len(shape) != 3 or shape[2] != ACTION_DIM:
                    raise ValueError(f"chunks: shape {tuple(shape)}, expected (n_candidates, n_steps, {ACTION_DIM})")
                n_candidates, n_steps = int(shape[0]), int(shape[1])
            # A count given alone must agree with the chunks (it was silently replaced).
            for name, want, got in (("n_candidates", given[0], n_candidates), ("n_steps", given[1], n_steps)):
                if want is not None and want != got:
                    raise ValueError(f"{name} = {want}, but the chunks hold {got}")
        if not 1 <= n_candidates <= MAX_CANDIDATES:
            raise ValueError(f"n_candidates {n_candidates} not in 1..={MAX_CANDIDATES}")
        if not 1 <= n_steps <= MAX_CHUNK_STEPS:
            raise ValueError(f"n_steps {n_steps} not in 1..={MAX_CHUNK_STEPS}")
        step_bytes = 4 * ACTION_DIM * n_steps
        _check_shape(chunks, (n_candidates, n_steps, ACTION_DIM), "chunks")
        data = bytes(_as_float32_bytes(chunks, n_candidates * n_steps * ACTION_DIM, "chunks"))
        _check_chunk_ranges(np.frombuffer(data, dtype=np.float32).reshape(n_candidates, n_steps, ACTION_DIM))
        stamp = _stamp(stamp_ns)
        _check_deadline(deadline_ns, stamp)

        def fill(m: CandidateBatch, seq: int) -> None:
            m.header.fill(MessageKind.CandidateBatch, seq, stamp)
            m.frame_seq, m.deadline_ns, m.instruction_id = frame_seq, deadline_ns, instruction_id
            m.n_candidates, m.n_steps = n_candidates, n_steps
            base = ctypes.addressof(m.chunks)
            for c in range(n_candidates):  # rows are MAX_CHUNK_STEPS long on the wire
                dst = base + 4 * ACTION_DIM * MAX_CHUNK_STEPS * c
                ctypes.memmove(dst, data[c * step_bytes : (c + 1) * step_bytes], step_bytes)

        return self.output(Stream.Batches).publish(fill)

    def publish_robot_state(
        self,
        q: Sequence[float],
        dq: Sequence[float],
        gripper: float,
        plugin_status: int = 0,
        stamp_ns: Optional[int] = None,
        commanded_gripper: Optional[float] = None,
        commanded_q: Optional[Sequence[float]] = None,
    ) -> int:
        """Publishes a RobotState (q [rad], dq [rad/s], measured gripper closedness, and the
        joints [rad] and closedness commanded now: ``q`` and ``gripper`` unless given; the daemon
        plans from the commanded joints), checked as the daemon checks it: every measured and
        commanded joint within one turn (a commanded NaN only with PLUGIN_STATUS_NO_STATE), dq
        finite and within MAX_MEASURED_JOINT_VELOCITY_RAD_S, both grippers within 0.1 of [0, 1],
        ``plugin_status`` a defined code (below PLUGIN_STATUS_CODES)."""
        if len(q) != ARM_JOINTS or len(dq) != ARM_JOINTS:
            raise ValueError(f"q and dq must have {ARM_JOINTS} values")
        if commanded_q is not None and len(commanded_q) != ARM_JOINTS:
            raise ValueError(f"commanded_q must have {ARM_JOINTS} values")
        plugin_status = _wire_uint(plugin_status, "plugin_status", 32)
        if plugin_status >= PLUGIN_STATUS_CODES:
            last = PLUGIN_STATUS_CODES - 1
            raise ValueError(f"plugin_status {plugin_status}: no such code (0..{last}); the daemon refuses it")
        q_rad, dq_rad_s, grip = [float(x) for x in q], [float(x) for x in dq], float(gripper)
        _check_measured(q_rad, grip, "q", "gripper")
        commanded = grip if commanded_gripper is None else float(commanded_gripper)
        _check_measured([], commanded, "q", "commanded_gripper")
        commanded_q_rad = list(q_rad) if commanded_q is None else [float(x) for x in commanded_q]
        # Nothing to command (NO_STATE): NaN allowed, anything else checked as a command.
        no_state = plugin_status == PLUGIN_STATUS_NO_STATE
        checked = [0.0 if no_state and math.isnan(v) else v for v in commanded_q_rad]
        _check_measured(checked, commanded, "commanded_q", "commanded_gripper")
        for j, v in enumerate(dq_rad_s):
            if not math.isfinite(v):
                raise ValueError(f"dq[{j}] = {v}: must be finite")
            if abs(v) > MAX_MEASURED_JOINT_VELOCITY_RAD_S:
                raise ValueError(
                    f"dq[{j}] = {v} rad/s is beyond the plausible |dq| <= {MAX_MEASURED_JOINT_VELOCITY_RAD_S} "
                    "(a velocity in deg/s?); the daemon refuses it"
                )
        stamp = _stamp(stamp_ns)

        def fill(m: RobotState, seq: int) -> None:
            m.header.fill(MessageKind.RobotState, seq, stamp)
            m.q[:], m.dq[:] = q_rad, dq_rad_s
            m.gripper, m.plugin_status = grip, plugin_status
            m.commanded_gripper = commanded
            m.commanded_q[:] = commanded_q_rad

        return self.output(Stream.RobotState).publish(fill)

    def subscribe_decisions(self) -> None:
        """Connects to the decision stream now (it keeps no history: subscribe before the
        batch is published)."""
        self.input(Stream.Decisions)

    def receive_decision(
        self, timeout_s: Optional[float] = 1.0, validate: bool = True
    ) -> Optional[PlanDecision]:
        """The next PlanDecision (a validated copy), or None after `timeout_s` [s] (None or
        infinity: wait until one arrives)."""
        decision = self.input(Stream.Decisions).receive(timeout_s)
        if decision is not None and validate:
            decision.validate()
        return decision

    def receive_status(self, timeout_s: Optional[float] = 1.0) -> Optional[Status]:
        """The next Status report (validated as ``Status::validate`` does: header, a known
        ``state`` and ``log_state``), or None after `timeout_s` [s] (None or infinity: no limit)."""
        status = self.input(Stream.Status).receive(timeout_s)
        if status is not None:
            status.validate()
        return status

    # ------------------------------------------------------------------ numpy-first API
    # Arrays in, arrays out: shapes come from the arrays, units are in the names and docstrings.

    def send_frame(
        self,
        latents: NDArray[np.float32],
        state: NDArray[np.floating],
        stamp_ns: Optional[int] = None,
        trial_id: int = 0,
    ) -> int:
        """Publishes a LatentFrame and returns its ``seq`` (batches name it as ``frame_seq``).

        ``latents``: float32 ``[n_views, tokens_per_view, features_per_token]`` (unitless world-model
        latents; the tiny demo model takes ``[2, 60, 256]``). ``state``: ``[8]``, 7 joint positions
        [rad] then gripper closedness [0 = open, 1 = closed], measured at capture. ``stamp_ns``:
        capture time [ns, CLOCK_MONOTONIC], default now. ``trial_id``: the trial (episode); a frame
        with a new id starts a fresh context in the daemon (memory, history, last trajectory and
        measured state), so give each episode its own. Raises ``ValueError`` naming the argument
        for a wrong shape, a non-finite value or a state the daemon refuses (a joint beyond one
        turn, the gripper beyond 0.1 of [0, 1]); nothing is sent then.
        """
        arr = _checked_array(latents, np.float32, 3, "latents")
        st = _checked_array(state, np.float32, 1, "state")
        if st.shape != (STATE_DIM,):
            raise ValueError(f"state: shape {st.shape}, expected ({STATE_DIM},)")
        n_views, tokens, features = arr.shape
        return self.publish_frame(
            arr, st.tolist(), n_views, tokens, features, stamp_ns=stamp_ns, trial_id=trial_id
        )

    def send_task(
        self, instruction_id: int, text: str, embedding: NDArray[np.float32], stamp_ns: Optional[int] = None
    ) -> int:
        """Publishes a TaskEmbedding and returns its ``seq``.

        ``instruction_id``: caller-chosen id that batches repeat. ``text``: the instruction, at most
        256 UTF-8 bytes. ``embedding``: float32 ``[n]``, 1 <= n <= 1024 (unitless; the tiny demo
        model takes n = 32).
        """
        emb = _checked_array(embedding, np.float32, 1, "embedding")
        return self.publish_task(instruction_id, text, emb, stamp_ns=stamp_ns)

    def send_batch(
        self,
        chunks: NDArray[np.float32],
        frame_seq: int,
        instruction_id: int,
        deadline_ns: Optional[int] = None,
        budget_s: float = 0.6,
        stamp_ns: Optional[int] = None,
    ) -> int:
        """Publishes a CandidateBatch and returns its ``seq`` (the decision's ``batch_seq``).

        ``chunks``: float32 ``[n_candidates, n_steps, 8]``: per 15 Hz control step 7 normalised
        joint-velocity commands in [-1, 1] (1 = 0.2 rad per step) then the gripper command
        (>= 0.5 closes); candidate 0 is what every fallback executes. ``frame_seq``: the frame the
        policy was conditioned on. ``deadline_ns``: absolute deadline [ns, CLOCK_MONOTONIC];
        default ``now + budget_s`` [s] (0.6 s is the reference execution window). ValueError for
        a wrong shape, a non-finite value or a command outside those ranges (the daemon would
        refuse the batch and execute its fallback); nothing is sent then.
        """
        arr = _checked_array(chunks, np.float32, 3, "chunks")
        if arr.shape[2] != ACTION_DIM:
            raise ValueError(f"chunks: shape {arr.shape}, last axis must be {ACTION_DIM}")
        if not (math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(f"budget_s must be finite and > 0 [s], got {budget_s}")
        stamp = _stamp(stamp_ns)  # checked before the deadline is computed from it
        deadline = stamp + int(budget_s * 1e9) if deadline_ns is None else deadline_ns
        return self.publish_batch(
            arr, frame_seq, deadline, instruction_id, arr.shape[0], arr.shape[1], stamp_ns=stamp
        )

    def send_robot_state(
        self,
        q_rad: NDArray[np.floating],
        dq_rad_s: NDArray[np.floating],
        gripper: float,
        stamp_ns: Optional[int] = None,
        commanded_gripper: Optional[float] = None,
        commanded_q_rad: Optional[NDArray[np.floating]] = None,
    ) -> int:
        """Publishes a RobotState: ``q_rad`` ``[7]`` [rad], ``dq_rad_s`` ``[7]`` [rad/s], gripper
        closedness [0, 1] (within 0.1 accepted) as measured and as commanded (default: the
        measured one), and the commanded joints ``commanded_q_rad`` ``[7]`` [rad] (default:
        ``q_rad``). Normally the control-loop plugin publishes these,
        not Python. ValueError for what the daemon would refuse; nothing is sent then."""
        q = _checked_array(q_rad, np.float64, 1, "q_rad")
        dq = _checked_array(dq_rad_s, np.float64, 1, "dq_rad_s")
        commanded_q = None
        if commanded_q_rad is not None:
            commanded_q = _checked_array(commanded_q_rad, np.float64, 1, "commanded_q_rad").tolist()
        return self.publish_robot_state(
            q.tolist(),
            dq.tolist(),
            gripper,
            stamp_ns=stamp_ns,
            commanded_gripper=commanded_gripper,
            commanded_q=commanded_q,
        )

    def wait_decision(self, batch_seq: int, timeout_s: Optional[float] = 1.0) -> Optional["Decision"]:
        """Waits up to ``timeout_s`` [s] (None or infinity: no limit) for the decision answering
        batch ``batch_seq``; decisions for other batches that arrive meanwhile are dropped. None
        on timeout. Call :meth:`subscribe_decisions` before publishing the batch (decisions keep
        no history)."""
        deadline = _wait_deadline(timeout_s)
        while True:
            # Look before giving up: with the time spent (or a timeout of 0) a decision already
            # waiting is still taken.
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self.receive_decision(timeout_s=left)
            if msg is not None and msg.batch_seq == batch_seq:
                return Decision.from_message(msg)
            if msg is None and left == 0.0:
                return None

    def next_decision(self, timeout_s: Optional[float] = 1.0) -> Optional["Decision"]:
        """The next decision, whatever batch it answers, or None after ``timeout_s`` [s] (None or
        infinity: no limit)."""
        msg = self.receive_decision(timeout_s=timeout_s)
        return None if msg is None else Decision.from_message(msg)

    def status_report(self, timeout_s: Optional[float] = 1.0) -> Optional["StatusReport"]:
        """The daemon's next Status report as a :class:`StatusReport`, or None after ``timeout_s``
        [s] (None or infinity: no limit)."""
        msg = self.receive_status(timeout_s=timeout_s)
        return None if msg is None else StatusReport.from_message(msg)


def _checked_array(values: Any, dtype: Any, ndim: int, what: str) -> NDArray[Any]:
    """``values`` as a C-contiguous array of ``dtype`` with ``ndim`` axes, all finite, else ValueError."""
    arr = np.ascontiguousarray(values, dtype=dtype)
    if arr.ndim != ndim:
        raise ValueError(f"{what}: {arr.ndim} axes (shape {arr.shape}), expected {ndim}")
    if arr.size == 0:
        raise ValueError(f"{what}: empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: contains NaN or infinity")
    return arr


@dataclass(frozen=True)
class Decision:
    """A received PlanDecision as numpy arrays (copies: safe to keep)."""

    batch_seq: int  # header.seq of the batch this answers
    frame_seq: int  # newest frame of the context used (0 if none)
    reason: DecisionReason
    chosen_index: int  # 0 for every fallback
    n_candidates: int
    evaluated_candidates: int
    advantages: NDArray[np.float32]  # [evaluated_candidates], unitless
    deadline_ns: int  # [ns, CLOCK_MONOTONIC]
    received_ns: int  # batch taken from shared memory [ns]
    published_ns: int  # handed to iceoryx2 [ns]
    compute_ns: Optional[int]  # imagination time [ns], None if it did not finish in time
    noise_seed: int
    model_id: str  # hex SHA-256 of weights and config
    activation_ns: int  # time of setpoint sample 0 [ns, CLOCK_MONOTONIC]
    period_ns: int  # setpoint sample period [ns]
    positions: NDArray[np.float64]  # [n_samples, 8]: 7 joints [rad], gripper closedness
    velocities: NDArray[np.float64]  # [n_samples, 8]: [rad/s], gripper [1/s]

    @staticmethod
    def from_message(msg: PlanDecision) -> "Decision":
        n_eval = min(int(msg.evaluated_candidates), MAX_CANDIDATES)
        n = min(int(msg.trajectory.n_samples), MAX_SETPOINT_SAMPLES)
        traj = msg.trajectory
        computed = msg.compute_end_ns >= msg.compute_start_ns > 0
        reason = msg.reason_enum()
        if reason is None:
            raise ValidationError("reason", f"unknown value {msg.reason}")
        return Decision(
            batch_seq=int(msg.batch_seq),
            frame_seq=int(msg.frame_seq),
            reason=reason,
            chosen_index=int(msg.chosen_index),
            n_candidates=int(msg.n_candidates),
            evaluated_candidates=n_eval,
            advantages=np.ctypeslib.as_array(msg.advantages)[:n_eval].copy(),
            deadline_ns=int(msg.deadline_ns),
            received_ns=int(msg.received_ns),
            published_ns=int(msg.published_ns),
            compute_ns=int(msg.compute_end_ns - msg.compute_start_ns) if computed else None,
            noise_seed=int(msg.noise_seed),
            model_id=bytes(msg.model_id).hex(),
            activation_ns=int(traj.activation_ns),
            period_ns=int(traj.period_ns),
            positions=np.ctypeslib.as_array(traj.positions)[: n * SETPOINT_CHANNELS]
            .reshape(n, SETPOINT_CHANNELS)
            .copy(),
            velocities=np.ctypeslib.as_array(traj.velocities)[: n * SETPOINT_CHANNELS]
            .reshape(n, SETPOINT_CHANNELS)
            .copy(),
        )

    @property
    def is_fallback(self) -> bool:
        """True for every ``Fallback*`` reason: the daemon's ranking was not used. That does not
        say what the arm does: most fallbacks execute candidate 0, a rejected batch or a
        self-refused decision gets a hold at the measured state, and ``FallbackReplayedBatch``,
        ``FallbackShutdown`` (or any decision before a robot state is known) carry no setpoints
        at all: see :attr:`executes`."""
        return self.reason not in (DecisionReason.Best, DecisionReason.BestDegraded)

    @property
    def executes(self) -> bool:
        """True when the decision carries setpoints (``trajectory.n_samples > 0``) for the arm;
        False when the plugin keeps doing what it does (a replayed batch, a daemon shutting down,
        no robot state known yet)."""
        return self.positions.shape[0] > 0

    @property
    def latency_s(self) -> float:
        """Receive-to-publish latency [s]."""
        return (self.published_ns - self.received_ns) * 1e-9

    @property
    def on_time(self) -> bool:
        """Published no later than the batch's deadline."""
        return self.published_ns <= self.deadline_ns

    def sample_times_ns(self) -> NDArray[np.int64]:
        """``[n_samples]`` time of each setpoint sample [ns, CLOCK_MONOTONIC]."""
        k = np.arange(self.positions.shape[0], dtype=np.int64)
        return np.int64(self.activation_ns) + k * np.int64(self.period_ns)


@dataclass(frozen=True)
class StatusReport:
    """A received Status report: daemon state and counters since start."""

    state: DaemonState
    started_ns: int  # [ns, CLOCK_MONOTONIC]
    frames_received: int
    frames_rejected: int
    batches_received: int
    batches_rejected: int
    decisions_published: int
    decisions_late: int
    decisions_by_reason: dict[DecisionReason, int]
    last_compute_ns: int  # [ns]
    last_latency_ns: int  # receive-to-publish [ns]
    tasks_rejected: int = 0
    batches_missed: int = 0  # batch sequence numbers skipped: never received, never answered
    replans: int = 0  # planned at rest from the commanded state: the plugin executed nothing of ours
    late_activations: int = 0  # published less than one loop tick before activation
    reserve_publish_ns: int = 0  # deadline reserve, publication part [ns]
    reserve_wake_ns: int = 0  # deadline reserve, wake part [ns]
    decisions_unplannable: int = 0  # model choices not plannable: a hold went out instead
    decisions_robot_state_too_old: int = 0  # no setpoints: the newest robot state was too old
    chunks_shortened: int = 0  # published chunks the setpoint planner shortened to come to rest
    chunks_braked: int = 0  # published chunks whose rest a brake replaced
    last_activation_pushed_ns: int = 0  # last activation moved past the earliest asked for [ns]
    log_state: LogState = LogState.Off  # what the decision log is doing now
    log_records_dropped: int = 0  # records the logger lost: queue full or I/O failure

    @staticmethod
    def from_message(msg: Status) -> "StatusReport":
        try:
            state = DaemonState(msg.state)
        except ValueError as e:
            raise ValidationError("state", f"unknown value {msg.state}") from e
        try:
            log_state = LogState(msg.log_state)
        except ValueError as e:
            raise ValidationError("log_state", f"unknown value {msg.log_state}") from e
        return StatusReport(
            state=state,
            started_ns=int(msg.started_ns),
            frames_received=int(msg.frames_received),
            frames_rejected=int(msg.frames_rejected),
            batches_received=int(msg.batches_received),
            batches_rejected=int(msg.batches_rejected),
            decisions_published=int(msg.decisions_published),
            decisions_late=int(msg.decisions_late),
            decisions_by_reason={
                r: int(msg.decisions_by_reason[int(r)]) for r in DecisionReason if int(r) < REASON_COUNT
            },
            last_compute_ns=int(msg.last_compute_ns),
            last_latency_ns=int(msg.last_latency_ns),
            tasks_rejected=int(msg.tasks_rejected),
            batches_missed=int(msg.batches_missed),
            replans=int(msg.replans),
            late_activations=int(msg.late_activations),
            reserve_publish_ns=int(msg.reserve_publish_ns),
            reserve_wake_ns=int(msg.reserve_wake_ns),
            decisions_unplannable=int(msg.decisions_unplannable),
            decisions_robot_state_too_old=int(msg.decisions_robot_state_too_old),
            chunks_shortened=int(msg.chunks_shortened),
            chunks_braked=int(msg.chunks_braked),
            last_activation_pushed_ns=int(msg.last_activation_pushed_ns),
            log_state=log_state,
            log_records_dropped=int(msg.log_records_dropped),
        )


# ----------------------------------------------------------------------------- layout dump


def layout_json(domain: str = DEFAULT_DOMAIN) -> dict[str, Any]:
    """Sizes, alignments, type names and field offsets of every mirror, the constants, and the
    service definitions of `domain`: what the Rust layout test compares."""
    structs = {}
    for t in WIRE_TYPES:
        structs[t.__name__] = {
            "size": ctypes.sizeof(t),
            "align": ctypes.alignment(t),
            "type_name": iox2.get_type_name(t),
            "fields": [[name, getattr(t, name).offset, getattr(t, name).size] for name, _ in t._fields_],
        }
    module = sys.modules[__name__]
    constants = {
        name: getattr(module, name)
        for name in dir(module)
        if name.isupper() and isinstance(getattr(module, name), int)
    }
    float_constants = {
        name: getattr(module, name)
        for name in dir(module)
        if name.isupper() and isinstance(getattr(module, name), float)
    }
    for e in (MessageKind, DecisionReason, DaemonState, LogState):
        for member in e:
            constants[f"{e.__name__}_{member.name}"] = int(member)
    ipc = WeaverIpc(domain)
    streams = {
        s.suffix: {
            "data": ipc.data_name(s),
            "event": ipc.event_name(s),
            "payload": s.payload.__name__,
            "qos": vars(s.qos),
        }
        for s in Stream
    }
    return {
        "structs": structs,
        "constants": constants,
        "float_constants": float_constants,
        "prefix": str(ipc.config.global_cfg.prefix.to_string()),
        "streams": streams,
    }


def main(argv: Sequence[str]) -> int:
    if len(argv) >= 1 and argv[0] == "layout":
        domain = argv[2] if len(argv) >= 3 and argv[1] == "--domain" else DEFAULT_DOMAIN
        print(json.dumps(layout_json(domain)))
        return 0
    print("usage: weaver_client.py layout [--domain DOMAIN]", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
