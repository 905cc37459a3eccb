//! Anytime planning is a kind of degrading: with `allow_degrade = false` the compute job gets no
//! stop time, so one batch is answered with all its candidates scored or with the deadline
//! fallback, never with a subset that depends on how loaded the machine was (review-rt
//! finding 1). With degrading allowed the stop is armed before the fallback instant.

mod safety_common;

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

use daemon::planner::backend::{BackendError, PlanBackend, PlanJob, PlanResult};
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use safety_common::*;

/// What the planner handed the compute thread: (candidates, stop_by_ns) per job.
type Jobs = Arc<Mutex<Vec<(usize, u64)>>>;

/// The scripted backend, recording each job it receives.
struct JobRecorder {
    inner: ScriptedBackend,
    jobs: Jobs,
}

impl PlanBackend for JobRecorder {
    fn model_id(&self) -> [u8; 32] {
        self.inner.model_id()
    }
    fn default_steps(&self) -> usize {
        self.inner.default_steps()
    }
    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError> {
        self.jobs
            .lock()
            .unwrap()
            .push((job.candidates, job.stop_by_ns));
        self.inner.plan(job, cancel, out)
    }
}

fn harness(settings: PlannerSettings) -> (Harness, Jobs) {
    let script = Arc::new(AtomicU8::new(Script::Score as u8));
    let jobs = Jobs::default();
    let backend = JobRecorder {
        inner: ScriptedBackend {
            script: script.clone(),
        },
        jobs: jobs.clone(),
    };
    let compute =
        ComputeHandle::spawn(backend, PlanJob::new(&layout()), || Box::new(|| {})).unwrap();
    let planner = Planner::new(
        layout(),
        settings,
        compute,
        RecordingExecutor::default(),
        now(),
    );
    let h = Harness {
        planner,
        script,
        sink: Capture {
            decisions: Vec::new(),
            send_delay_ns: 0,
        },
        records: Records::default(),
    };
    (h, jobs)
}

/// One valid 4-candidate batch due in 600 ms (the reference window); returns the job it got.
fn one_job(allow_degrade: bool) -> (usize, u64, u64) {
    let mut s = settings();
    s.allow_degrade = allow_degrade;
    let (mut h, jobs) = harness(s);
    h.context(3);
    let b = batch(1, 3, 4, 600_000_000);
    h.batch(&b, 1).expect("accepted");
    h.until_decisions(1);
    let jobs = jobs.lock().unwrap();
    assert_eq!(jobs.len(), 1, "one job dispatched");
    let (candidates, stop_by_ns) = jobs[0];
    assert_eq!(h.script.load(Ordering::Acquire), Script::Score as u8);
    (candidates, stop_by_ns, b.deadline_ns)
}

#[test]
fn staging_without_degrade_arms_no_anytime_stop() {
    let (candidates, stop_by_ns, _) = one_job(false);
    assert_eq!(candidates, 4, "every candidate asked for is evaluated");
    assert_eq!(
        stop_by_ns, 0,
        "no anytime stop without allow_degrade: the full batch or the deadline fallback"
    );
}

#[test]
fn staging_with_degrade_arms_the_anytime_stop_before_the_deadline() {
    let (_, stop_by_ns, deadline_ns) = one_job(true);
    assert!(stop_by_ns > 0, "the anytime stop is armed");
    assert!(stop_by_ns < deadline_ns, "and lies before the deadline");
}
