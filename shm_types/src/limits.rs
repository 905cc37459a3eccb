//! Capacity constants: the single place that fixes every message size.
//!
//! Changing any of these changes the wire layout; bump [`SCHEMA_VERSION`] and regenerate the C
//! header and Python mirrors (the layout tests fail until you do).

/// Magic number at the start of every message header: ASCII "WVR1" read as a little-endian
/// `u32`. Written as a literal (not `from_le_bytes`) so cbindgen can export it to C.
pub const MAGIC: u32 = 0x3152_5657;
const _: () = assert!(MAGIC == u32::from_le_bytes(*b"WVR1"));

/// Version of this wire schema. A receiver rejects any other value.
pub const SCHEMA_VERSION: u16 = 1;

/// Camera views per frame (the reference uses `wrist_left`, `exterior_1_left`).
pub const MAX_VIEWS: usize = 2;

/// Latent elements per view: tokens × features. 240 × 64 (`spatial_size` 2) and 60 × 256
/// (`spatial_size` 4) both equal 15 360, so one capacity holds either layout.
pub const MAX_LATENT_ELEMENTS_PER_VIEW: usize = 15_360;

/// Upper bound on patch tokens per view accepted from the wire.
pub const MAX_TOKENS_PER_VIEW: usize = 240;

/// Upper bound on features per patch token accepted from the wire.
pub const MAX_FEATURES_PER_TOKEN: usize = 256;

/// World-model state dimension: 7 joint positions [rad] + gripper closedness [0, 1].
pub const STATE_DIM: usize = 8;

/// Franka Panda arm joints.
pub const ARM_JOINTS: usize = 7;

/// Per-control-step command width: 7 joint-velocity commands + gripper command.
pub const ACTION_DIM: usize = 8;

/// Maximum candidates per batch (B_MAX).
pub const MAX_CANDIDATES: usize = 16;

/// Maximum 15 Hz control steps per candidate chunk.
pub const MAX_CHUNK_STEPS: usize = 32;

/// Largest magnitude of a joint-velocity command in [`crate::CandidateBatch::chunks`]
/// (normalised; 1 ≙ the per-step delta limit, 0.2 rad). Larger values are refused, not clamped.
pub const CHUNK_JOINT_COMMAND_MAX: f32 = 1.0;

/// Range of the gripper command in [`crate::CandidateBatch::chunks`] (0 = open, 1 = closed;
/// ≥ 0.5 closes). Values outside are refused, not clamped.
pub const CHUNK_GRIPPER_MIN: f32 = 0.0;
/// See [`CHUNK_GRIPPER_MIN`].
pub const CHUNK_GRIPPER_MAX: f32 = 1.0;

/// Largest measured joint position the daemon accepts, in a `RobotState` or a frame's state
/// [rad] (one turn).
// Written out (2π, exactly `core::f64::consts::TAU`) so cbindgen exports it to the C header.
#[allow(clippy::approx_constant)]
pub const MAX_MEASURED_JOINT_RAD: f64 = 6.283185307179586;
/// Largest measured joint velocity magnitude accepted in a `RobotState` [rad/s]. The Franka
/// Panda's limits are 2.175 / 2.61 rad/s (`weaver_limits::JointLimits::franka_panda`, which asserts
/// that each lies at most half of this); 10 rad/s leaves room for a filtered or noisy measurement
/// overshooting them (a reflex, a collision) while refusing what is no measurement: garbage (a
/// finite 1e300) or a velocity in deg/s (a joint at 2.61 rad/s reads 150).
pub const MAX_MEASURED_JOINT_VELOCITY_RAD_S: f64 = 10.0;
/// Slack around [0, 1] the daemon accepts for a measured (or commanded) gripper closedness.
pub const MEASURED_GRIPPER_SLACK: f64 = 0.1;

/// How far a message's `header.stamp_ns` may lie ahead of the receiver's clock [ns]: every
/// process reads the same `CLOCK_MONOTONIC`, so this only covers the instant between reading
/// the clock and stamping. A later stamp is refused (it would make an old frame look fresh).
pub const MAX_STAMP_AHEAD_NS: u64 = 1_000_000;

/// Largest magnitude of a latent element in [`crate::LatentFrame::latents`] (unitless). The
/// encoder sends SD3-scaled VAE latents, `(z − 0.0609)·1.5305` ≈ N(0, 1) (the reference fixtures'
/// inputs stay below 5); 1e4 is far beyond any real latent and far below f32 overflow in the
/// model. A larger finite value (1e30) would make every candidate's score identical (candidate 0
/// reported as `best`) or NaN, so it is refused, not clamped.
pub const MAX_LATENT_ABS: f32 = 1.0e4;

/// Largest magnitude of an element of [`crate::TaskEmbedding::embedding`] (unitless). CLIP's
/// pooled output is layer-normed, of order 1 (the fixtures' task vectors stay below 2); the same
/// reasoning as [`MAX_LATENT_ABS`].
pub const MAX_TASK_EMBEDDING_ABS: f32 = 1.0e4;

/// Number of control-plugin status codes (`RobotState::plugin_status`, 0 ..= 4: the
/// `WEAVER_PLUGIN_*` codes of `weaver_plugin.h`, `adapters::PluginStatus`). A larger value is
/// refused; the plugin crate asserts that its enum matches.
pub const PLUGIN_STATUS_CODES: u32 = 5;

/// `RobotState::plugin_status` of a plugin with nothing to command (`adapters::PluginStatus::
/// NoState`, `WEAVER_PLUGIN_NO_STATE`: nothing reported since it opened or restarted): the only
/// status whose `commanded_q` may be NaN.
pub const PLUGIN_STATUS_NO_STATE: u32 = 4;

/// Number of refusal codes (`RobotState::last_refusal_code`, 0 = none ..= 14: the
/// `WEAVER_REFUSAL_*` codes, `weaver_limits::safety::RefusalReason::CODES`, which asserts it).
pub const REFUSAL_CODES: u32 = 15;

/// Maximum UTF-8 bytes of an instruction text.
pub const MAX_TASK_TEXT_BYTES: usize = 256;

/// Maximum task-embedding width (CLIP ViT-L/14 pooled output is 768).
pub const MAX_TASK_EMBEDDING: usize = 1024;

/// Setpoint channels: 7 joints + gripper.
pub const SETPOINT_CHANNELS: usize = 8;

/// Maximum setpoint samples in one decision (≥ 1 s at 1 kHz).
pub const MAX_SETPOINT_SAMPLES: usize = 1024;

/// Number of [`crate::DecisionReason`] variants (sizes the per-reason counters in `Status`).
pub const REASON_COUNT: usize = 13;

/// Bytes of the model identity (SHA-256 of weights and config).
pub const MODEL_ID_BYTES: usize = 32;

/// Flat capacity of [`crate::LatentFrame::latents`]: `MAX_VIEWS · MAX_LATENT_ELEMENTS_PER_VIEW`.
/// Named (not written inline in the array type) so cbindgen can size the C array.
pub const MAX_LATENT_ELEMENTS: usize = MAX_VIEWS * MAX_LATENT_ELEMENTS_PER_VIEW;

/// Flat capacity of [`crate::CandidateBatch::chunks`]:
/// `MAX_CANDIDATES · MAX_CHUNK_STEPS · ACTION_DIM`.
pub const MAX_CHUNK_ELEMENTS: usize = MAX_CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM;

/// Flat capacity of each of [`crate::SetpointTrajectory::positions`] and `velocities`:
/// `MAX_SETPOINT_SAMPLES · SETPOINT_CHANNELS`.
pub const MAX_SETPOINT_ELEMENTS: usize = MAX_SETPOINT_SAMPLES * SETPOINT_CHANNELS;
