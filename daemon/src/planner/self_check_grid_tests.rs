//! The self-check's grid rule is the plugin's ([`weaver_limits::safety::joins_on_grid`]).

use super::*;
use adapters::{PluginConfig, PluginCore};
use shm_types::header::{MessageHeader, MessageKind};
use weaver_limits::safety::RefusalReason;
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

const MS: u64 = 1_000_000;

/// Decision `seq` with a one-sample hold at `q` activating at `t_a` (what the outbox sends for a
/// batch it cannot use, planned at rest).
fn hold_at(q: &[f64; ARM_JOINTS], t_a: u64, seq: u64) -> Box<PlanDecision> {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    gen.generate(
        &CommandedState::at_rest(*q, 0.0),
        &JointTargets::default(),
        t_a,
        &mut d.trajectory,
    )
    .unwrap();
    d.header = MessageHeader::new(MessageKind::PlanDecision, seq, t_a - 5 * MS);
    d.n_candidates = 1;
    d.evaluated_candidates = 1;
    d
}

/// The plugin's verdict on `second` while it executes `first` (activated at its instant), the
/// loop ticking every millisecond at rest at `q`.
fn plugin_verdict(
    q: &[f64; ARM_JOINTS],
    first: &PlanDecision,
    second: &PlanDecision,
) -> Result<(), RefusalReason> {
    let mut core = PluginCore::new(PluginConfig::default());
    let t0 = first.trajectory.activation_ns;
    let mut t = t0 - 4 * MS;
    let tick = |core: &mut PluginCore, t: u64| {
        let s = core.setpoint(t);
        core.report_state(&s.q_rad, &[0.0; ARM_JOINTS], s.gripper, t);
    };
    core.report_state(q, &[0.0; ARM_JOINTS], 0.0, t - MS);
    tick(&mut core, t);
    core.deliver(first, t).expect("intake");
    while t < t0 {
        t += MS;
        tick(&mut core, t);
    }
    // Activated (a one-sample hold also ends in that tick: the plugin holds its sample).
    assert_eq!(core.stats().trajectories_activated, 1);
    core.deliver(second, t).expect("intake");
    while t < second.trajectory.activation_ns + MS {
        t += MS;
        tick(&mut core, t);
    }
    match core.feedback().last_refusal {
        Some((reason, seq)) if seq == second.header.seq => Err(reason),
        _ => Ok(()),
    }
}

// A trajectory activating off the grid of the one the plugin executes, within three periods of
// its end, is refused `OffGrid` by the plugin; the self-check passed it (the join itself, at
// rest at the same position, is fine), so the daemon published a decision the plugin refuses.
#[test]
fn a_switch_off_the_executed_trajectorys_grid_is_refused_as_the_plugin_refuses_it() {
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let t0 = 1_000 * MS;
    let first = hold_at(&home, t0, 1);
    assert_eq!(first.trajectory.n_samples, 1);
    for (offset_ns, plugin_refuses) in [
        (1_500_000, true),
        (2_999_999, true),
        (2 * MS, false),
        (3 * MS, false),
        (3_500_000, false),
    ] {
        let mut check = SelfCheck::new(TrajectoryLimits::default());
        check.record_published(&first.trajectory, 1, &home);
        let second = hold_at(&home, t0 + offset_ns, 2);
        let ours = check.check(&second.trajectory, &home).map_err(|r| r.reason);
        let theirs = plugin_verdict(&home, &first, &second);
        assert_eq!(
            theirs.is_err(),
            plugin_refuses,
            "+{offset_ns} ns: plugin {theirs:?}"
        );
        assert_eq!(ours, theirs, "+{offset_ns} ns: self-check vs plugin");
        if plugin_refuses {
            assert_eq!(ours, Err(RefusalReason::OffGrid));
        }
    }
}
