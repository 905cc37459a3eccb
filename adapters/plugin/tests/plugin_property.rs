//! Seeded property test of the plugin: tens of thousands of random and adversarial decisions
//! (valid switches mid-motion, steps, wrong periods, ending while moving, time-compressed moves,
//! late / early / duplicate / replayed deliveries, garbage bits, offset starts, off-grid switches,
//! noise, positions beyond the limits, decisions without setpoints, bursts that supersede each
//! other) delivered to [`adapters::PluginCore`] while a perfect robot follows it on an exact 1 kHz
//! grid. The property: every finite difference (velocity, acceleration, jerk) of the whole
//! command stream stays inside the Franka Panda limits and every position inside the joint range.
//! Also: valid decisions are never refused, hostile ones are refused for the expected reason where
//! it is determined, and a decision without setpoints is a no-op that changes no feedback the
//! daemon reads. `WEAVER_PLUGIN_CASES` sets the number of decisions (default 20 000).

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use std::collections::BTreeMap;

use adapters::PluginStatus;
use common::Rng;
use safety_common::*;
use shm_types::{PlanDecision, SetpointTrajectory};
use weaver_limits::safety::RefusalReason;
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    Valid,
    Step,
    Period,
    EndsMoving,
    Compressed,
    Late,
    TooEarly,
    Duplicate,
    OldSeq,
    Garbage,
    Offset,
    OffGrid,
    Noise,
    BeyondLimit,
    NoSetpoints,
    Burst,
}

const KINDS: [Kind; 16] = [
    Kind::Valid,
    Kind::Step,
    Kind::Period,
    Kind::EndsMoving,
    Kind::Compressed,
    Kind::Late,
    Kind::TooEarly,
    Kind::Duplicate,
    Kind::OldSeq,
    Kind::Garbage,
    Kind::Offset,
    Kind::OffGrid,
    Kind::Noise,
    Kind::BeyondLimit,
    Kind::NoSetpoints,
    Kind::Burst,
];

/// What a decision should end as, where the test can tell.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    Accepted,
    Refused(RefusalReason),
    RefusedAny,
    Either,
}

#[derive(Default, Debug)]
struct Tally {
    delivered: u64,
    activated: u64,
    refused: BTreeMap<&'static str, u64>,
}

struct Episode {
    robot: Robot,
    /// Plans the valid decisions; `in_sync` while its last trajectory is what the plugin
    /// executes (activated without a start offset).
    main: Moves,
    in_sync: bool,
    /// Plans hostile variants without disturbing `main`.
    scratch: SetpointGenerator,
    seq: u64,
    last_forwarded: Option<Box<PlanDecision>>,
}

fn random_delta(rng: &mut Rng, scale: f64) -> [f64; 7] {
    std::array::from_fn(|_| rng.uniform(-scale, scale))
}

impl Episode {
    fn new(rng: &mut Rng) -> Self {
        let q0: [f64; 7] = std::array::from_fn(|j| HOME[j] + rng.uniform(-0.3, 0.3));
        let mut robot = Robot::new(q0);
        robot.run_ms(5);
        Self {
            robot,
            main: Moves::default(),
            in_sync: false,
            scratch: SetpointGenerator::new(SmoothingConfig::default()).unwrap(),
            seq: 0,
            last_forwarded: None,
        }
    }

    fn now(&self) -> u64 {
        self.robot.t_ns
    }

    /// The position the plugin commands now (it holds or moves from there).
    fn commanded(&self) -> [f64; 7] {
        *self.robot.commands.last().unwrap()
    }

    fn holding(&self) -> bool {
        self.robot
            .last
            .is_none_or(|s| s.status != PluginStatus::Tracking)
    }

    fn wait_for_hold(&mut self) {
        if !self.holding() {
            self.robot.run_until_holding(1);
        }
    }

    /// A valid decision's trajectory: the continuation of what is executed (mid-motion switch or
    /// from its end), or from rest at the held position.
    /// Also whether the smoother's guard found it clean (a flagged one may be refused).
    fn valid(&mut self, rng: &mut Rng) -> (Box<SetpointTrajectory>, bool) {
        let delta = random_delta(rng, 0.35);
        if self.in_sync {
            let earliest = self.now() + MS + rng.uniform(0.0, 5.0e6) as u64;
            let (t, r) = self.main.continuation_report(earliest, delta);
            return (t, r.guard.is_clean());
        }
        self.wait_for_hold();
        let q = self.commanded();
        let act = self.now() + 2 * MS + rng.uniform(0.0, 1.0e6) as u64;
        self.main.gen.reset();
        let targets: Vec<[f64; 7]> = (1..=6)
            .map(|k| std::array::from_fn(|j| q[j] + delta[j] * (k as f64 / 6.0)))
            .collect();
        let (t, r) = self
            .main
            .through_report(&CommandedState::at_rest(q, 0.0), &targets, act);
        (t, r.guard.is_clean())
    }

    /// A base for hostile variants: a trajectory that would join what is executed (when the test
    /// knows it), planned by `scratch`.
    fn base(&mut self, rng: &mut Rng) -> Box<SetpointTrajectory> {
        let delta = random_delta(rng, 0.35);
        let earliest = self.now() + MS + rng.uniform(0.0, 5.0e6) as u64;
        let (start, act) = if self.in_sync {
            let act = self.main.gen.aligned_activation(earliest);
            (self.main.gen.commanded_state_at(act).unwrap(), act)
        } else {
            (CommandedState::at_rest(self.commanded(), 0.0), earliest)
        };
        let targets: Vec<[f64; 7]> = (1..=4)
            .map(|k| std::array::from_fn(|j| start.q_rad[j] + delta[j] * (k as f64 / 4.0)))
            .collect();
        let mut scratch = Moves {
            gen: std::mem::replace(
                &mut self.scratch,
                SetpointGenerator::new(SmoothingConfig::default()).unwrap(),
            ),
        };
        scratch.gen.reset();
        let t = scratch.through(&start, &targets, act);
        self.scratch = scratch.gen;
        t
    }

    /// Builds one decision of `kind`; returns it with what it should end as.
    fn build(&mut self, kind: Kind, rng: &mut Rng) -> (Box<PlanDecision>, Expect) {
        self.seq += 1;
        let seq = self.seq;
        match kind {
            Kind::Valid => {
                let (t, clean) = self.valid(rng);
                let expect = if clean {
                    Expect::Accepted
                } else {
                    Expect::Either
                };
                (decision(seq, &t), expect)
            }
            Kind::Step => {
                let mut t = self.base(rng);
                let n = t.n_samples as usize;
                let (k0, j) = (
                    1 + (rng.next_u64() as usize) % (n - 1),
                    rng.next_u64() as usize % 7,
                );
                let step = rng.uniform(0.01, 0.3)
                    * if rng.next_u64().is_multiple_of(2) {
                        1.0
                    } else {
                        -1.0
                    };
                let inside = (k0..n).all(|k| {
                    let q = t.position(k)[j] + step;
                    q > Q_MIN[j] + 0.05 && q < Q_MAX[j] - 0.05
                });
                if !inside {
                    return (decision(seq, &t), Expect::Either);
                }
                for k in k0..n {
                    t.positions[k * 8 + j] += step;
                }
                (decision(seq, &t), Expect::Refused(RefusalReason::Velocity))
            }
            Kind::Period => {
                let mut t = self.base(rng);
                let choices = [
                    1u64, 1_000, 999_999, 1_000_001, 2_000_000, 10_000_000, 500_000,
                ];
                t.period_ns = choices[rng.next_u64() as usize % choices.len()];
                (
                    decision(seq, &t),
                    Expect::Refused(RefusalReason::PeriodOutOfRange),
                )
            }
            Kind::EndsMoving => {
                let mut t = self.base(rng);
                let n = t.n_samples as usize;
                let k = 1 + (rng.next_u64() as usize) % (n - 1);
                t.n_samples = k as u32 + 1;
                let moving = t.velocity(k)[..7].iter().any(|v| v.abs() > 1e-3);
                let expect = if moving {
                    Expect::Refused(RefusalReason::EndsMoving)
                } else {
                    Expect::Either
                };
                (decision(seq, &t), expect)
            }
            Kind::Compressed => {
                let mut t = self.base(rng);
                let n = t.n_samples as usize;
                let factor = 2 + rng.next_u64() as usize % 3;
                let m = (n - 1) / factor + 1;
                for k in 0..m {
                    for c in 0..8 {
                        t.positions[k * 8 + c] = t.positions[k * factor * 8 + c];
                        t.velocities[k * 8 + c] = t.velocities[k * factor * 8 + c];
                    }
                }
                let last = (n - 1) * 8;
                for c in 0..8 {
                    t.positions[m * 8 - 8 + c] = t.positions[last + c];
                    t.velocities[m * 8 - 8 + c] = t.velocities[last + c];
                }
                t.n_samples = m as u32;
                (decision(seq, &t), Expect::Either)
            }
            Kind::Late => {
                let mut t = self.base(rng);
                t.activation_ns = self.now() - MS - rng.uniform(0.0, 300e6) as u64;
                (decision(seq, &t), Expect::Refused(RefusalReason::Late))
            }
            Kind::TooEarly => {
                let mut t = self.base(rng);
                t.activation_ns = self.now() + 2_100 * MS + rng.uniform(0.0, 1e12) as u64;
                (decision(seq, &t), Expect::Refused(RefusalReason::TooEarly))
            }
            Kind::Duplicate => match &self.last_forwarded {
                Some(d) => (d.clone(), Expect::Refused(RefusalReason::StaleSequence)),
                None => {
                    let t = self.base(rng);
                    (decision(seq, &t), Expect::Either)
                }
            },
            Kind::OldSeq => match &self.last_forwarded {
                Some(d) => {
                    let mut d = d.clone();
                    d.header.seq = d.header.seq.saturating_sub(1 + rng.next_u64() % 5).max(1);
                    (d, Expect::Refused(RefusalReason::StaleSequence))
                }
                None => {
                    let t = self.base(rng);
                    (decision(seq, &t), Expect::Either)
                }
            },
            Kind::Garbage => {
                let t = self.base(rng);
                let mut d = decision(seq, &t);
                garble(&mut d, rng);
                (d, Expect::RefusedAny)
            }
            Kind::Offset => {
                self.wait_for_hold();
                let q = self.commanded();
                let mut far = false;
                let q_off: [f64; 7] = std::array::from_fn(|j| {
                    let d = rng.uniform(-3e-3, 3e-3);
                    far |= d.abs() > 2e-3;
                    q[j] + d
                });
                let act = self.now() + 2 * MS + rng.uniform(0.0, 3e6) as u64;
                let t = self.main.start_at_rest(q_off, random_delta(rng, 0.3), act);
                self.in_sync = false;
                let expect = if far {
                    Expect::Refused(RefusalReason::NotAtJoinState)
                } else {
                    Expect::Accepted
                };
                (decision(seq, &t), expect)
            }
            Kind::OffGrid => {
                let mut t = self.base(rng);
                t.activation_ns += 1 + rng.next_u64() % (MS - 1);
                let executing_moves = self.in_sync
                    && !self.holding()
                    && self
                        .main
                        .gen
                        .commanded_state_at(t.activation_ns + 4 * MS)
                        .is_some_and(|s| s.dq_rad_s.iter().any(|v| v.abs() > 1e-3));
                let expect = if executing_moves {
                    Expect::Refused(RefusalReason::OffGrid)
                } else {
                    Expect::Either
                };
                (decision(seq, &t), expect)
            }
            Kind::Noise => {
                let mut t = self.base(rng);
                let amp = 10f64.powf(rng.uniform(-10.0, -3.0));
                for k in 0..t.n_samples as usize {
                    for j in 0..7 {
                        t.positions[k * 8 + j] += rng.uniform(-amp, amp);
                    }
                }
                (decision(seq, &t), Expect::Either)
            }
            Kind::BeyondLimit => {
                let mut t = self.base(rng);
                let k = rng.next_u64() as usize % t.n_samples as usize;
                let j = rng.next_u64() as usize % 7;
                t.positions[k * 8 + j] = if rng.next_u64().is_multiple_of(2) {
                    Q_MAX[j] + rng.uniform(-0.02, 1.0)
                } else {
                    Q_MIN[j] - rng.uniform(-0.02, 1.0)
                };
                (
                    decision(seq, &t),
                    Expect::Refused(RefusalReason::PositionOutsideLimits),
                )
            }
            Kind::NoSetpoints => {
                // The daemon's answer to a replayed batch: `n_samples = 0`, the rest of the
                // trajectory whatever its buffer held. A no-op, never a refusal.
                let mut d = decision(seq, &self.base(rng));
                d.trajectory.n_samples = 0;
                (d, Expect::Either)
            }
            Kind::Burst => unreachable!("delivered by run_burst"),
        }
    }
}

/// Random bits in random places: header, counts, period, activation, samples (NaN, inf, huge).
fn garble(d: &mut PlanDecision, rng: &mut Rng) {
    let specials = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        1e300,
        -1e300,
        f64::MIN_POSITIVE,
    ];
    for _ in 0..1 + rng.next_u64() % 4 {
        match rng.next_u64() % 8 {
            0 => d.header.magic = rng.next_u64() as u32,
            1 => d.header.kind = rng.next_u64() as u16,
            2 => d.trajectory.n_samples = rng.next_u64() as u32,
            3 => d.trajectory.n_samples = 0,
            4 => d.trajectory.period_ns = rng.next_u64(),
            5 => {
                let i = rng.next_u64() as usize % (d.trajectory.n_samples.max(1) as usize * 8);
                d.trajectory.positions[i.min(d.trajectory.positions.len() - 1)] =
                    f64::from_bits(rng.next_u64());
            }
            6 => {
                let i = rng.next_u64() as usize % (d.trajectory.n_samples.max(1) as usize * 8);
                d.trajectory.positions[i.min(d.trajectory.positions.len() - 1)] =
                    specials[rng.next_u64() as usize % specials.len()];
            }
            _ => {
                let i = rng.next_u64() as usize % (d.trajectory.n_samples.max(1) as usize * 8);
                d.trajectory.velocities[i.min(d.trajectory.velocities.len() - 1)] =
                    specials[rng.next_u64() as usize % specials.len()];
            }
        }
    }
    // Garbage that happened to keep every check passing would not be garbage: force one bad field
    // (a NaN sample is no bad field of a decision without samples, which is valid: a no-op).
    if rng.next_u64().is_multiple_of(2) && d.trajectory.n_samples != 0 {
        d.trajectory.positions[0] = f64::NAN;
    } else {
        d.trajectory.n_samples = d.trajectory.n_samples.wrapping_add(2_000);
    }
}

/// Delivers `d` now and runs the loop past its activation (when near) plus a random while; returns
/// whether it was activated and the refusal reason of this decision, if any.
fn deliver_and_run(
    ep: &mut Episode,
    d: &PlanDecision,
    rng: &mut Rng,
) -> (bool, Option<RefusalReason>) {
    let before = ep.robot.core.stats();
    let now = ep.now();
    if ep.robot.core.deliver(d, now).is_ok() {
        ep.last_forwarded = Some(Box::new(*d));
    }
    let act = d.trajectory.activation_ns;
    if act >= now && act < now + 100 * MS {
        while ep.robot.t_ns <= act + MS {
            ep.robot.step();
        }
    }
    ep.robot.run_ms(1 + rng.next_u64() % 30);
    let after = ep.robot.core.stats();
    let activated = after.trajectories_activated > before.trajectories_activated;
    let refused = match ep.robot.core.feedback().last_refusal {
        Some((r, seq))
            if seq == d.header.seq && after.refusals_by_reason != before.refusals_by_reason =>
        {
            Some(r)
        }
        _ => None,
    };
    (activated, refused)
}

#[test]
fn random_and_adversarial_decisions_never_leave_the_limits() {
    let cases: u64 = std::env::var("WEAVER_PLUGIN_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let mut rng = Rng(0x5EED_0012);
    let mut tallies: BTreeMap<Kind, Tally> = BTreeMap::new();
    let mut delivered = 0u64;
    let mut cycles = 0u64;
    let mut worst = Worst::default();
    let mut episode_no = 0;
    while delivered < cases {
        episode_no += 1;
        let mut ep = Episode::new(&mut rng);
        let decisions = 10 + rng.next_u64() % 50;
        for _ in 0..decisions {
            let kind = KINDS[rng.next_u64() as usize % KINDS.len()];
            let tally = tallies.entry(kind).or_default();
            if kind == Kind::Burst {
                // Several decisions back to back; each pending one is superseded by the next.
                for _ in 0..2 + rng.next_u64() % 3 {
                    let sub = KINDS[rng.next_u64() as usize % 4];
                    let (d, _) = ep.build(sub, &mut rng);
                    let now = ep.now();
                    let _ = ep.robot.core.deliver(&d, now);
                    for _ in 0..rng.next_u64() % 2 {
                        ep.robot.step();
                    }
                    tally.delivered += 1;
                    delivered += 1;
                }
                ep.robot.run_ms(10 + rng.next_u64() % 30);
                ep.in_sync = false;
                continue;
            }
            let (d, expect) = ep.build(kind, &mut rng);
            if kind == Kind::NoSetpoints {
                // Accepted, forwards nothing, and the feedback the daemon reads is unchanged:
                // no refusal counted, `last_refused_decision_seq` and the executed seq kept.
                let (before, stats_before) = (ep.robot.core.feedback(), ep.robot.core.stats());
                let now = ep.now();
                let what = format!("episode {episode_no} {kind:?} seq {}", d.header.seq);
                assert_eq!(ep.robot.core.deliver(&d, now), Ok(()), "{what}");
                let stats = ep.robot.core.stats();
                assert_eq!(ep.robot.core.feedback(), before, "{what}");
                assert_eq!(
                    stats.decisions_without_setpoints,
                    stats_before.decisions_without_setpoints + 1,
                    "{what}"
                );
                assert_eq!(
                    (stats.decisions_rejected, stats.trajectories_forwarded),
                    (
                        stats_before.decisions_rejected,
                        stats_before.trajectories_forwarded
                    ),
                    "{what}"
                );
                ep.last_forwarded = Some(d);
                ep.robot.run_ms(1 + rng.next_u64() % 30);
                tally.delivered += 1;
                delivered += 1;
                continue;
            }
            let (activated, refused) = deliver_and_run(&mut ep, &d, &mut rng);
            tally.delivered += 1;
            delivered += 1;
            if activated {
                tally.activated += 1;
            }
            if let Some(r) = refused {
                *tally.refused.entry(r.name()).or_default() += 1;
            }
            let what = format!("episode {episode_no} {kind:?} seq {}", d.header.seq);
            match expect {
                Expect::Accepted => {
                    assert!(
                        activated && refused.is_none(),
                        "{what}: refused {refused:?}"
                    );
                }
                Expect::Refused(reason) => {
                    assert_eq!(refused, Some(reason), "{what}");
                    assert!(!activated, "{what}");
                }
                Expect::RefusedAny => assert!(refused.is_some() && !activated, "{what}"),
                Expect::Either => {}
            }
            match (kind, activated) {
                (Kind::Valid, true) => ep.in_sync = true,
                (_, true) => ep.in_sync = false,
                _ => {}
            }
        }
        ep.robot.run_until_holding(20);
        cycles += ep.robot.commands.len() as u64;
        let mut w = Worst::default();
        if let Some(v) = first_violation(&ep.robot.commands, &mut w) {
            panic!("episode {episode_no}: {v}");
        }
        worst.velocity = worst.velocity.max(w.velocity);
        worst.acceleration = worst.acceleration.max(w.acceleration);
        worst.jerk = worst.jerk.max(w.jerk);
        let stats = ep.robot.core.stats();
        let refusals: u64 = stats.refusals_by_reason.iter().sum();
        assert_eq!(refusals, stats.decisions_rejected + stats.switches_refused);
        assert_eq!(
            stats.decisions_received,
            stats.decisions_rejected
                + stats.trajectories_forwarded
                + stats.decisions_without_setpoints
        );
        // Every forwarded trajectory is accounted for once, bursts included; at most one (a
        // garbled activation up to 2 s ahead) is still pending.
        let accounted =
            stats.trajectories_activated + stats.switches_refused + stats.trajectories_superseded;
        let pending = stats.trajectories_forwarded.checked_sub(accounted);
        assert!(
            matches!(pending, Some(0 | 1)),
            "episode {episode_no}: {stats:?}"
        );
    }
    println!("{delivered} decisions, {episode_no} episodes, {cycles} cycles at 1 kHz");
    println!(
        "worst finite difference / limit: velocity {:.3}, acceleration {:.3}, jerk {:.3}",
        worst.velocity, worst.acceleration, worst.jerk
    );
    for (kind, t) in &tallies {
        println!(
            "{kind:?}: delivered {} activated {} refused {:?}",
            t.delivered, t.activated, t.refused
        );
    }
    // Every hostile kind was actually exercised and refused somewhere.
    for kind in [
        Kind::Step,
        Kind::Period,
        Kind::Late,
        Kind::TooEarly,
        Kind::Garbage,
    ] {
        assert!(
            tallies[&kind].refused.values().sum::<u64>() > 0,
            "{kind:?} never refused"
        );
    }
    assert!(
        tallies[&Kind::Valid].activated > cases / 40,
        "valid switches ran"
    );
}
