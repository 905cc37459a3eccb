//! `weaver-sim`: a synthetic camera encoder (5 Hz `LatentFrame`s), a synthetic policy
//! (`CandidateBatch`es with the reference planner's execution window as deadline) and a simulated
//! 1 kHz robot that follows the daemon's setpoints through the control-loop plugin and publishes
//! `RobotState`. Separate process from the daemon, talking over iceoryx2 only.

pub mod stats;
pub mod synth;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use adapters::{Plugin, PluginConfig};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::limits::{ARM_JOINTS, MAX_CANDIDATES, MAX_CHUNK_STEPS, MAX_TASK_EMBEDDING};
use shm_types::services::{monotonic_ns, Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, PlanDecision, TaskEmbedding};

use stats::{DecisionStats, DecisionTiming};
use synth::{fill_batch, fill_frame, fill_task, Damage, FrameLayout, HOME_Q_RAD};

type Svc = ipc::Service;

/// Simulator settings.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub domain: String,
    /// How long to publish [s]; then wait for outstanding decisions until each one's deadline
    /// has passed, plus `drain_s`.
    pub seconds: f64,
    pub drain_s: f64,
    /// Camera rate [Hz] (reference: 5).
    pub frame_hz: f64,
    /// A batch every this many frames (reference: 9 control steps = 3 frames).
    pub frames_per_batch: u64,
    /// Batches per policy tick (1; > 1 = burst).
    pub burst: u64,
    pub candidates: usize,
    /// Control steps per candidate (reference: 15).
    pub steps: usize,
    /// Deadline after the batch stamp [ms] (reference execution window 9/15 s = 600 ms).
    pub deadline_ms: f64,
    /// Every n-th batch is malformed (0 = never).
    pub malformed_every: u64,
    pub task_dim: usize,
    pub layout: FrameLayout,
    pub seed: u64,
    /// Run the simulated robot (plugin + 1 kHz loop).
    pub robot: bool,
    /// Print one JSON line per decision.
    pub json: bool,
    /// Stop early on this flag.
    pub stop: Option<Arc<AtomicBool>>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            domain: shm_types::services::DEFAULT_DOMAIN.into(),
            seconds: 10.0,
            drain_s: 2.0,
            frame_hz: 5.0,
            frames_per_batch: 3,
            burst: 1,
            candidates: 4,
            steps: 15,
            deadline_ms: 600.0,
            malformed_every: 0,
            task_dim: 32,
            layout: FrameLayout::default(),
            seed: 7,
            robot: true,
            json: false,
            stop: None,
        }
    }
}

/// Longest run [s]: far beyond any test, far below where the nanosecond arithmetic of the run
/// (start + seconds, stamp + deadline) could overflow.
pub const MAX_SECONDS: f64 = 1e7;
/// Fastest camera [Hz]: one frame per millisecond, the robot loop's period.
pub const MAX_FRAME_HZ: f64 = 1000.0;
/// Longest batch deadline [ms]: one hour; nothing that plans a robot's next second waits longer.
pub const MAX_DEADLINE_MS: f64 = 3_600_000.0;

/// `Ok` if `value` is a number in (0, `max`], else what is wrong with option `name`.
pub fn check_positive(name: &str, value: f64, max: f64) -> Result<(), String> {
    if value.is_finite() && value > 0.0 && value <= max {
        Ok(())
    } else {
        Err(format!("{name} {value}: expected a number > 0 and ≤ {max}"))
    }
}

fn check_count(name: &str, value: u64, max: u64) -> Result<(), String> {
    if (1..=max).contains(&value) {
        Ok(())
    } else {
        Err(format!("{name} {value}: expected 1 to {max}"))
    }
}

impl SimConfig {
    /// Whether the simulator can run with these settings (each error names its option); a value
    /// out of range would divide by zero, overflow the run's clock or index past a message.
    pub fn validate(&self) -> Result<(), String> {
        check_positive("--seconds", self.seconds, MAX_SECONDS)?;
        check_positive("--frame-hz", self.frame_hz, MAX_FRAME_HZ)?;
        check_positive("--deadline-ms", self.deadline_ms, MAX_DEADLINE_MS)?;
        if !(self.drain_s.is_finite() && (0.0..=MAX_SECONDS).contains(&self.drain_s)) {
            return Err(format!(
                "drain {} s: expected 0 to {MAX_SECONDS}",
                self.drain_s
            ));
        }
        check_count("--frames-per-batch", self.frames_per_batch, u32::MAX as u64)?;
        check_count("--burst", self.burst, u32::MAX as u64)?;
        check_count(
            "--candidates",
            self.candidates as u64,
            MAX_CANDIDATES as u64,
        )?;
        check_count("steps", self.steps as u64, MAX_CHUNK_STEPS as u64)?;
        check_count(
            "--task-dim",
            self.task_dim as u64,
            MAX_TASK_EMBEDDING as u64,
        )
    }
}

/// Whose decision a client received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Addressee {
    /// The answer to one of its batches still waiting for one.
    Ours,
    /// The answer to a batch the daemon received before this client sent its first: a dead
    /// predecessor's, published after this client subscribed.
    Foreign,
    /// An invalid decision, a second one for a batch, or one for a batch nobody sent.
    Unexpected,
}

/// Sorts decision `d` by the batches still waiting for a decision (`outstanding`: seq →
/// deadline) and the stamp of this client's first batch. A predecessor numbered its batches
/// from 1 too: a decision is ours only if its deadline is the one we sent with that seq.
pub fn addressee(
    d: &PlanDecision,
    outstanding: &BTreeMap<u64, u64>,
    first_sent_ns: Option<u64>,
) -> Addressee {
    if d.validate().is_err() {
        return Addressee::Unexpected;
    }
    if outstanding.get(&d.batch_seq) == Some(&d.deadline_ns) {
        return Addressee::Ours;
    }
    // One publisher port per stream: every batch the daemon received since our first one was
    // ours, so only what it received before can be someone else's.
    if first_sent_ns.is_none_or(|first| d.received_ns < first) {
        return Addressee::Foreign;
    }
    Addressee::Unexpected
}

/// Shared pose of the simulated robot (the plugin's setpoint, perfectly tracked).
#[derive(Debug, Clone, Copy)]
struct Pose {
    q_rad: [f64; ARM_JOINTS],
    gripper: f64,
}

fn robot_loop(domain: String, pose: Arc<Mutex<Pose>>, stop: Arc<AtomicBool>) -> Result<(), String> {
    // The simulated robot takes each command when it is given (no hardware repeating it every
    // millisecond), so a loop the machine's load slows down skips samples harmlessly: it is not
    // held as a slow loop would be on a real arm.
    let config = PluginConfig {
        loop_rate_calls: 0,
        ..PluginConfig::default()
    };
    let mut plugin = Plugin::open_with(&domain, config).map_err(|e| e.to_string())?;
    let mut q = HOME_Q_RAD;
    let mut previous = q;
    // When `q` and `previous` were the setpoints: the velocity is their difference over the time
    // between, not over the nominal 1 ms (a tick late on a loaded machine would read several
    // times the real velocity, beyond what the daemon accepts as a measurement).
    let (mut q_ns, mut previous_ns) = (monotonic_ns(), monotonic_ns());
    let period = Duration::from_millis(1);
    let mut next = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        let mut dq = [0.0f64; ARM_JOINTS];
        let dt_s = q_ns.saturating_sub(previous_ns) as f64 * 1e-9;
        if dt_s > 0.0 {
            for j in 0..ARM_JOINTS {
                dq[j] = (q[j] - previous[j]) / dt_s;
            }
        }
        let gripper = pose.lock().map(|p| p.gripper).unwrap_or(0.0);
        plugin.report_state(&q, &dq, gripper, now);
        let sp = plugin.setpoint(now);
        (previous, previous_ns) = (q, q_ns);
        (q, q_ns) = (sp.q_rad, now);
        if let Ok(mut p) = pose.lock() {
            p.q_rad = q;
            p.gripper = sp.gripper;
        }
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    plugin.close();
    Ok(())
}

/// What a run saw.
#[derive(Debug, Clone, Default)]
pub struct SimReport {
    pub stats: DecisionStats,
    pub frames_sent: u64,
}

/// A client's decision ports: the subscriber and the listener woken after each decision.
pub type DecisionPorts = (Subscriber<Svc, PlanDecision, ()>, Listener<Svc>);

/// Opens a client's [`DecisionPorts`].
pub fn decision_ports(ipc: &WeaverIpc, node: &Node<Svc>) -> Result<DecisionPorts, String> {
    let decisions = ipc
        .subscriber::<Svc, PlanDecision>(node, Stream::Decisions)
        .map_err(|e| e.to_string())?;
    let listener = ipc
        .listener(node, Stream::Decisions)
        .map_err(|e| e.to_string())?;
    Ok((decisions, listener))
}

/// Runs the simulator until `seconds` pass (or `stop`), then drains outstanding decisions.
pub fn run(
    config: &SimConfig,
    mut on_decision: impl FnMut(&PlanDecision),
) -> Result<SimReport, String> {
    config.validate()?;
    let ipc = WeaverIpc::new(&config.domain).map_err(|e| e.to_string())?;
    let node = ipc.node::<Svc>("weaver-sim").map_err(|e| e.to_string())?;
    let frames = ipc
        .publisher::<Svc, LatentFrame>(&node, Stream::Frames)
        .map_err(|e| e.to_string())?;
    let frames_ev = ipc
        .notifier(&node, Stream::Frames)
        .map_err(|e| e.to_string())?;
    let tasks = ipc
        .publisher::<Svc, TaskEmbedding>(&node, Stream::Task)
        .map_err(|e| e.to_string())?;
    let tasks_ev = ipc
        .notifier(&node, Stream::Task)
        .map_err(|e| e.to_string())?;
    let batches = ipc
        .publisher::<Svc, CandidateBatch>(&node, Stream::Batches)
        .map_err(|e| e.to_string())?;
    let batches_ev = ipc
        .notifier(&node, Stream::Batches)
        .map_err(|e| e.to_string())?;
    let (decisions, decisions_ev) = decision_ports(&ipc, &node)?;

    let stop = config
        .stop
        .clone()
        .unwrap_or_else(|| Arc::new(AtomicBool::new(false)));
    let robot_stop = Arc::new(AtomicBool::new(false));
    let pose = Arc::new(Mutex::new(Pose {
        q_rad: HOME_Q_RAD,
        gripper: 0.0,
    }));
    let robot = if config.robot {
        let (domain, pose, robot_stop) = (config.domain.clone(), pose.clone(), robot_stop.clone());
        Some(
            std::thread::Builder::new()
                .name("sim-robot".into())
                .spawn(move || robot_loop(domain, pose, robot_stop))
                .map_err(|e| e.to_string())?,
        )
    } else {
        None
    };

    let instruction_id = 1u64;
    let mut task = TaskEmbedding::boxed_zeroed();
    fill_task(
        &mut task,
        1,
        instruction_id,
        "put the cube in the bowl",
        config.task_dim,
        monotonic_ns(),
    );
    tasks.send_copy(*task).map_err(|e| format!("task: {e:?}"))?;
    let _ = tasks_ev.notify();

    let mut report = SimReport::default();
    let mut frame = LatentFrame::boxed_zeroed();
    let mut batch = CandidateBatch::boxed_zeroed();
    let mut expected = BTreeMap::<u64, u64>::new(); // batch seq → deadline
    let mut first_sent_ns = None;
    let start = monotonic_ns();
    let end = start.saturating_add((config.seconds * 1e9) as u64);
    let frame_period = (1e9 / config.frame_hz) as u64;
    let deadline_after_ns = (config.deadline_ms * 1e6) as u64;
    let mut next_frame = start;
    let (mut frame_seq, mut batch_seq) = (0u64, 0u64);
    // A batch is lost only once its own deadline has passed (plus the drain grace) without a
    // decision: a batch sent just before `end` may legitimately be answered seconds later.
    let drain_ns = (config.drain_s * 1e9) as u64;
    let drain_end = |now: u64, expected: &BTreeMap<u64, u64>| {
        let last_deadline = expected.values().copied().max().unwrap_or(end);
        now >= end.max(last_deadline).saturating_add(drain_ns)
    };
    loop {
        let now = monotonic_ns();
        let publishing = now < end && !stop.load(Ordering::Relaxed);
        if !publishing && (expected.is_empty() || drain_end(now, &expected)) {
            break;
        }
        if publishing && now >= next_frame {
            let p = *pose.lock().map_err(|_| "pose lock poisoned")?;
            frame_seq += 1;
            let stamp = monotonic_ns();
            fill_frame(
                &mut frame,
                config.layout,
                config.seed,
                frame_seq,
                stamp,
                &p.q_rad,
                p.gripper,
            );
            let mut sample = frames
                .loan_uninit()
                .map_err(|e| format!("frame loan: {e:?}"))?;
            *LatentFrame::zeroed_in(sample.payload_mut()) = *frame;
            unsafe { sample.assume_init() }
                .send()
                .map_err(|e| format!("frame send: {e:?}"))?;
            let _ = frames_ev.notify();
            report.frames_sent += 1;
            if frame_seq % 25 == 0 {
                // Re-announce the task now and then (a restarted daemon gets it from history too).
                let _ = tasks.send_copy(*task);
                let _ = tasks_ev.notify();
            }
            if frame_seq % config.frames_per_batch == 0 {
                for _ in 0..config.burst {
                    batch_seq += 1;
                    let stamp = monotonic_ns();
                    let deadline = stamp.saturating_add(deadline_after_ns);
                    fill_batch(
                        &mut batch,
                        batch_seq,
                        frame_seq,
                        instruction_id,
                        config.candidates,
                        config.steps,
                        deadline,
                        stamp,
                        &p.q_rad,
                        config.seed,
                    );
                    if config.malformed_every > 0 && batch_seq % config.malformed_every == 0 {
                        let damage = Damage::nth(report.stats.malformed_sent);
                        damage.apply(&mut batch);
                        report.stats.malformed_sent += 1;
                        report.stats.malformed_by_kind[damage as usize] += 1;
                    }
                    let mut sample = batches
                        .loan_uninit()
                        .map_err(|e| format!("batch loan: {e:?}"))?;
                    *CandidateBatch::zeroed_in(sample.payload_mut()) = *batch;
                    unsafe { sample.assume_init() }
                        .send()
                        .map_err(|e| format!("batch send: {e:?}"))?;
                    let _ = batches_ev.notify();
                    report.stats.batches_sent += 1;
                    expected.insert(batch_seq, deadline);
                    first_sent_ns.get_or_insert(stamp);
                }
            }
            next_frame = next_frame.saturating_add(frame_period);
        }
        let wait_ns = next_frame
            .saturating_sub(monotonic_ns())
            .clamp(100_000, 50_000_000);
        // Woken by the daemon's notification: the arrival stamped below is when the decision
        // was in hand, not when the next poll happened to look.
        let _ = decisions_ev.timed_wait(|_| {}, Duration::from_nanos(wait_ns));
        while let Ok(Some(d)) = decisions.receive() {
            let arrived_ns = monotonic_ns();
            let s = &mut report.stats;
            match addressee(&d, &expected, first_sent_ns) {
                Addressee::Ours => {}
                Addressee::Foreign => {
                    s.foreign += 1;
                    continue;
                }
                Addressee::Unexpected => {
                    s.unexpected += 1;
                    s.decisions += 1;
                    continue;
                }
            }
            expected.remove(&d.batch_seq);
            let timing = DecisionTiming::of(&d, arrived_ns);
            s.record(DecisionReason::from_u32(d.reason), &timing);
            on_decision(&d);
            if config.json {
                println!("{}", decision_json(&d, &timing));
            }
        }
    }
    robot_stop.store(true, Ordering::Relaxed);
    if let Some(r) = robot {
        r.join().map_err(|_| "robot thread panicked")??;
    }
    Ok(report)
}

/// One decision as a JSON line, with its timing at this client.
pub fn decision_json(d: &PlanDecision, timing: &DecisionTiming) -> String {
    let reason = DecisionReason::from_u32(d.reason).map_or("unknown", |r| r.name());
    let n = d.evaluated_candidates as usize;
    serde_json::json!({
        "batch_seq": d.batch_seq,
        "frame_seq": d.frame_seq,
        "reason": reason,
        "chosen": d.chosen_index,
        "evaluated": d.evaluated_candidates,
        "advantages": &d.advantages[..n.min(d.advantages.len())],
        "advantage_bits": d.advantages[..n.min(d.advantages.len())].iter().map(|a| a.to_bits()).collect::<Vec<_>>(),
        "latency_ms": timing.latency_ms,
        "slack_ms": timing.published_slack_ms,
        "arrival_slack_ms": timing.slack_ms,
        "samples": d.trajectory.n_samples,
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::header::{MessageHeader, MessageKind};

    #[test]
    fn settings_that_would_divide_by_zero_or_overflow_the_clock_are_refused() {
        assert_eq!(SimConfig::default().validate(), Ok(()));
        let refused = |change: fn(&mut SimConfig), option: &str| {
            let mut c = SimConfig::default();
            change(&mut c);
            let err = c.validate().unwrap_err();
            assert!(err.starts_with(option), "{err}");
        };
        refused(|c| c.frame_hz = 0.0, "--frame-hz 0");
        refused(|c| c.frame_hz = f64::INFINITY, "--frame-hz inf");
        refused(|c| c.seconds = 1e300, "--seconds");
        refused(|c| c.seconds = f64::NAN, "--seconds NaN");
        refused(|c| c.deadline_ms = 0.0, "--deadline-ms 0");
        refused(|c| c.deadline_ms = -5.0, "--deadline-ms -5");
        refused(|c| c.deadline_ms = f64::NAN, "--deadline-ms NaN");
        refused(|c| c.frames_per_batch = 0, "--frames-per-batch 0");
        refused(|c| c.burst = 0, "--burst 0");
        refused(|c| c.candidates = MAX_CANDIDATES + 1, "--candidates");
        refused(|c| c.task_dim = MAX_TASK_EMBEDDING + 1, "--task-dim");
    }

    fn decision(batch_seq: u64, deadline_ns: u64, received_ns: u64) -> Box<PlanDecision> {
        let mut d = PlanDecision::boxed_zeroed();
        d.header = MessageHeader::new(MessageKind::PlanDecision, batch_seq, received_ns);
        d.batch_seq = batch_seq;
        d.deadline_ns = deadline_ns;
        d.received_ns = received_ns;
        d.n_candidates = 2;
        d.reason = DecisionReason::Best as u32;
        d
    }

    // A second decision for one batch must count against the daemon; one for a dead
    // predecessor's batch of the same seq (received before this client sent anything) not.
    #[test]
    fn a_second_decision_for_a_batch_is_unexpected_a_predecessors_is_foreign() {
        let first_sent = Some(1_000);
        let mut outstanding = BTreeMap::from([(1, 9_000), (2, 9_500)]);
        let ours = decision(1, 9_000, 1_100);
        assert!(ours.validate().is_ok());
        assert_eq!(addressee(&ours, &outstanding, first_sent), Addressee::Ours);
        outstanding.remove(&1);
        assert_eq!(
            addressee(&ours, &outstanding, first_sent),
            Addressee::Unexpected
        );
        let never_sent = decision(7, 9_000, 1_200);
        assert_eq!(
            addressee(&never_sent, &outstanding, first_sent),
            Addressee::Unexpected
        );
        let predecessors = decision(2, 4_000, 900);
        assert_eq!(
            addressee(&predecessors, &outstanding, first_sent),
            Addressee::Foreign
        );
        assert_eq!(
            addressee(&predecessors, &outstanding, None),
            Addressee::Foreign
        );
        let mut invalid = decision(2, 9_500, 1_100);
        invalid.reason = 999;
        assert_eq!(
            addressee(&invalid, &outstanding, first_sent),
            Addressee::Unexpected
        );
    }

    #[test]
    fn three_malformed_batches_in_a_row_carry_every_kind_of_damage() {
        let kinds: Vec<Damage> = (0..3).map(Damage::nth).collect();
        assert_eq!(kinds, Damage::ALL.to_vec());
        assert_eq!(Damage::nth(3), Damage::ALL[0]);
    }
}
