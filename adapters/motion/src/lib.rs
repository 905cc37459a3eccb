//! The robot side of the weaver planner's motion: everything between a chosen candidate chunk and
//! the setpoints the control-loop plugin (`adapters`) executes.
//!
//! * [`adapter`]: the reference action adapter (15 Hz joint-velocity chunk → predicted joint and
//!   gripper trajectory → normalised 5 Hz world-model actions and states), batched over B.
//! * [`golden`]: checks the adapter against the reference fixture.
//! * [`command`]: chunk → 15 Hz joint-position targets (reference executor or adapter-following).
//! * [`smoothing`]: targets → jerk-limited 1 kHz setpoints within the Franka Panda limits
//!   (`weaver-limits`), continuous across switches, every sample guarded.
//! * [`planner`]: command model + smoother + continuity bookkeeping in one call.
//!
//! # The daemon's two entry points
//!
//! ```no_run
//! # use weaver_motion::{adapter::*, planner::SetpointPlanner, command::CommandConfig, smoothing::SmoothingConfig};
//! # fn f(batch: &shm_types::CandidateBatch, decision: &mut shm_types::PlanDecision,
//! #      q_rad: [f64; 7], gripper: f64, chosen: usize, earliest_activation_ns: u64)
//! #      -> Result<(), Box<dyn std::error::Error>> {
//! // At start (allocates everything once):
//! let mut adapter = ActionAdapter::from_files(
//!     "model2_15_14.pth".as_ref(), "norm_stats_relabel.json".as_ref())?;
//! let mut adapted = AdapterOutput::default();
//! let mut planner = SetpointPlanner::new(CommandConfig::default(), SmoothingConfig::default())?;
//!
//! // 1. Per batch: all B candidates from the current raw state (q [rad], closedness) →
//! //    `adapted.candidate_actions_norm(b)` / `candidate_states_norm(b)`: [5][8] f32 each
//! //    (keep the first h frames). Allocation-free.
//! let measured = RawState { q_rad, gripper };
//! adapter.convert_batch(batch, &measured, &mut adapted)?;
//!
//! // 2. Per decision: the chosen chunk → `decision.trajectory`, starting from the previous
//! //    trajectory's commanded p, v, a at the (grid-aligned) activation stamp. Allocation-free.
//! let report = planner.plan(&ChunkView::from_batch(batch)?, &adapted, chosen,
//!                           earliest_activation_ns, &measured, &mut decision.trajectory)?;
//! assert!(report.guard.is_clean()); // else: the limit guard clamped or flagged samples
//! # Ok(()) }
//! ```
// weaver-golden: for an adapter fixture dir call `weaver_motion::golden::check_adapter_fixture(dir, weights)`.

pub mod adapter;
pub mod command;
pub mod golden;
pub mod planner;
pub mod smoothing;
