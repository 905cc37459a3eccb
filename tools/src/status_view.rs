//! What `weaver-status` makes of the daemon's `Status` and the control-loop plugin's
//! `RobotState` as they arrive over iceoryx2: a health verdict (its exit code), a report for an
//! operator, one line per status for `--watch`, and JSON in the decision log's own encoding
//! (`weaver_log::schema::{status_json, robot_state_json}`), so a monitor reads the same field
//! names live as `weaver-audit` reads from a file.

use adapters::PluginStatus;
use shm_types::{DaemonState, DecisionReason, LogState, RobotState, Status};
use weaver_limits::safety::RefusalReason;

/// A robot state older than this is shown as stale: the plugin publishes every 10 ms, and the
/// daemon's own default `max_robot_state_age_ms` is 200.
pub const PLUGIN_STALE_NS: u64 = 1_000_000_000;

/// The newest status and robot state received, with their age when they were judged.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    pub status: Option<Received<Status>>,
    pub robot: Option<Received<RobotState>>,
}

/// A validated message and how old its stamp was (CLOCK_MONOTONIC now − stamp) [ns].
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    pub message: T,
    pub age_ns: u64,
}

impl Snapshot {
    /// The same messages aged to `now_ns` (CLOCK_MONOTONIC) from their stamps: a message kept
    /// because nothing newer came grows old with the time that passed (a watch kept showing a
    /// dead control loop's last state as a few milliseconds old, and the loop as live).
    pub fn aged_to(mut self, now_ns: u64) -> Self {
        if let Some(s) = &mut self.status {
            s.age_ns = now_ns.saturating_sub(s.message.header.stamp_ns);
        }
        if let Some(r) = &mut self.robot {
            r.age_ns = now_ns.saturating_sub(r.message.header.stamp_ns);
        }
        self
    }
}

/// The verdict on a [`Snapshot`]; [`Health::exit_code`] is the program's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Health {
    /// A fresh status from a daemon that serves (ready, or waiting for its first frame or task)
    /// with its log writing (or logging off by configuration).
    Serving,
    /// A fresh status, but something an operator must look at (each reason in words).
    Degraded(Vec<String>),
    /// No status at all, or only one older than the allowed age: no daemon serves this domain
    /// (never started, exited, or stalled).
    NoDaemon(String),
}

impl Health {
    /// 0 serving, 1 no daemon, 3 degraded (2 is the command line's usage error).
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Serving => 0,
            Self::NoDaemon(_) => 1,
            Self::Degraded(_) => 3,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::Serving => "serving",
            Self::Degraded(_) => "degraded",
            Self::NoDaemon(_) => "no_daemon",
        }
    }

    fn reasons(&self) -> Vec<String> {
        match self {
            Self::Serving => Vec::new(),
            Self::Degraded(why) => why.clone(),
            Self::NoDaemon(why) => vec![why.clone()],
        }
    }
}

/// What the judge checks beyond the daemon's own state.
#[derive(Debug, Clone, Copy)]
pub struct Expectations {
    /// A status older than this means no daemon [ns] (the daemon publishes every
    /// `status_period_ms`, 1 s by default).
    pub max_status_age_ns: u64,
    /// A control-loop plugin must be publishing robot states and not hold stale.
    pub require_plugin: bool,
}

/// The verdict: see [`Health`].
pub fn judge(snapshot: &Snapshot, expect: &Expectations) -> Health {
    let Some(status) = &snapshot.status else {
        return Health::NoDaemon("no status received".into());
    };
    if status.age_ns > expect.max_status_age_ns {
        return Health::NoDaemon(format!(
            "the newest status is {:.1} s old (allowed {:.1} s): the daemon stopped publishing",
            secs(status.age_ns),
            secs(expect.max_status_age_ns)
        ));
    }
    let s = &status.message;
    let mut why = Vec::new();
    match DaemonState::from_u32(s.state) {
        Some(DaemonState::Ready | DaemonState::WaitingForContext) => {}
        _ => why.push(format!("daemon {}", state_name(s.state))),
    }
    match LogState::from_u32(s.log_state) {
        Some(LogState::Writing | LogState::Off) => {}
        _ => why.push(format!(
            "decision log {}: decisions are not reaching a file",
            log_state_name(s.log_state)
        )),
    }
    if expect.require_plugin {
        match &snapshot.robot {
            None => why.push("no robot state from a control-loop plugin".into()),
            Some(r) if r.age_ns > PLUGIN_STALE_NS => why.push(format!(
                "the newest robot state is {:.1} s old: the control loop stopped publishing",
                secs(r.age_ns)
            )),
            Some(r) => match PluginStatus::from_u32(r.message.plugin_status) {
                Some(PluginStatus::HoldingStale) => {
                    why.push("plugin holding_stale: no decision reaches it".into())
                }
                Some(PluginStatus::NoState) => {
                    why.push("plugin no_state: the loop has reported no joints".into())
                }
                _ => {}
            },
        }
    }
    if why.is_empty() {
        Health::Serving
    } else {
        Health::Degraded(why)
    }
}

/// The operator's report of one snapshot (several lines, no trailing newline).
pub fn render_report(domain: &str, snapshot: &Snapshot, health: &Health) -> String {
    let mut out = Vec::new();
    match &snapshot.status {
        None => out.push(format!("weaverd on domain {domain:?}: no status")),
        Some(Received { message: s, age_ns }) => {
            let up_ns = s.header.stamp_ns.saturating_sub(s.started_ns);
            out.push(format!(
                "weaverd on domain {domain:?}: {}, status seq {} {:.2} s old, up {:.0} s",
                state_name(s.state),
                s.header.seq,
                secs(*age_ns),
                secs(up_ns)
            ));
            out.push(format!(
                "  log: {}, {} records dropped",
                log_state_name(s.log_state),
                s.log_records_dropped
            ));
            out.push(format!(
                "  decisions: {} published, {} late, {} late results; {}",
                s.decisions_published,
                s.decisions_late,
                s.late_results,
                reasons_nonzero(&s.decisions_by_reason)
            ));
            out.push(format!(
                "  input: frames {} ({} rejected), batches {} ({} rejected, {} missed), tasks {} \
                 ({} rejected), robot states {} ({} rejected); receive errors {}, send failures {}",
                s.frames_received,
                s.frames_rejected,
                s.batches_received,
                s.batches_rejected,
                s.batches_missed,
                s.tasks_received,
                s.tasks_rejected,
                s.robot_states_received,
                s.robot_states_rejected,
                s.receive_errors,
                s.send_failures
            ));
            out.push(format!(
                "  compute: last {:.1} ms, latency {:.1} ms, faults {}, self-refused {}, \
                 unplannable {}, robot state too old {}; reserve {:.1} ms publish + {:.1} ms wake",
                ms(s.last_compute_ns),
                ms(s.last_latency_ns),
                s.compute_faults,
                s.decisions_self_refused,
                s.decisions_unplannable,
                s.decisions_robot_state_too_old,
                ms(s.reserve_publish_ns),
                ms(s.reserve_wake_ns)
            ));
            out.push(format!(
                "  motion: replans {}, late activations {}, chunks shortened {}, braked {}, \
                 last activation pushed {:.1} ms",
                s.replans,
                s.late_activations,
                s.chunks_shortened,
                s.chunks_braked,
                ms(s.last_activation_pushed_ns)
            ));
        }
    }
    out.push(match &snapshot.robot {
        None => "plugin: no robot state".to_string(),
        Some(Received { message: r, age_ns }) => format!(
            "plugin: {}, active decision {}, {} refusals (last: {} of decision {}), robot state \
             {:.3} s old{}",
            plugin_status_name(r.plugin_status),
            r.active_decision_seq,
            r.refusals,
            refusal_name(r.last_refusal_code),
            r.last_refused_decision_seq,
            secs(*age_ns),
            if *age_ns > PLUGIN_STALE_NS {
                " (stale)"
            } else {
                ""
            }
        ),
    });
    let reasons = health.reasons();
    out.push(if reasons.is_empty() {
        format!("health: {}", health.name())
    } else {
        format!("health: {} ({})", health.name(), reasons.join("; "))
    });
    out.join("\n")
}

/// One `--watch` line: this status against the one before it (counts since then as `+n`).
pub fn render_line(previous: Option<&Status>, snapshot: &Snapshot) -> String {
    let Some(Received { message: s, .. }) = &snapshot.status else {
        return "no status".into();
    };
    let delta =
        |now: u64, before: fn(&Status) -> u64| now.saturating_sub(previous.map_or(0, before));
    let mut by_reason = [0u64; shm_types::limits::REASON_COUNT];
    for (i, n) in by_reason.iter_mut().enumerate() {
        *n = s.decisions_by_reason[i]
            .saturating_sub(previous.map_or(0, |p| p.decisions_by_reason[i]));
    }
    let mut line = format!(
        "seq {} {} | decisions +{} ({}) late +{} | rejected +{} | log {} dropped +{}",
        s.header.seq,
        state_name(s.state),
        delta(s.decisions_published, |p| p.decisions_published),
        reasons_nonzero(&by_reason),
        delta(s.decisions_late, |p| p.decisions_late),
        delta(rejected(s), rejected),
        log_state_name(s.log_state),
        delta(s.log_records_dropped, |p| p.log_records_dropped),
    );
    if let Some(Received { message: r, age_ns }) = &snapshot.robot {
        line.push_str(&format!(
            " | plugin {} refusals {} (last {}){}",
            plugin_status_name(r.plugin_status),
            r.refusals,
            refusal_name(r.last_refusal_code),
            if *age_ns > PLUGIN_STALE_NS {
                " stale"
            } else {
                ""
            }
        ));
    }
    line
}

/// The snapshot as one JSON object: `health`, `reasons`, `domain`, `status` and `robot_state`
/// as the decision log encodes them (`null` when none arrived), their ages [ms], and the names
/// of the plugin's numeric codes.
pub fn to_json(domain: &str, snapshot: &Snapshot, health: &Health) -> serde_json::Value {
    let mut buf = Vec::new();
    let status = snapshot.status.as_ref().map(|s| {
        weaver_log::schema::status_json(&s.message, &mut buf);
        serde_json::from_slice::<serde_json::Value>(&buf).unwrap_or(serde_json::Value::Null)
    });
    let robot = snapshot.robot.as_ref().map(|r| {
        weaver_log::schema::robot_state_json(&r.message, &mut buf);
        let mut value =
            serde_json::from_slice::<serde_json::Value>(&buf).unwrap_or(serde_json::Value::Null);
        if let Some(map) = value.as_object_mut() {
            map.insert(
                "plugin_status_name".into(),
                plugin_status_name(r.message.plugin_status).into(),
            );
            map.insert(
                "last_refusal_name".into(),
                refusal_name(r.message.last_refusal_code).into(),
            );
        }
        value
    });
    serde_json::json!({
        "domain": domain,
        "health": health.name(),
        "reasons": health.reasons(),
        "status_age_ms": snapshot.status.as_ref().map(|s| ms(s.age_ns)),
        "status": status,
        "robot_state_age_ms": snapshot.robot.as_ref().map(|r| ms(r.age_ns)),
        "robot_state": robot,
    })
}

/// Every input refused by validation; saturating (the counters come from shared memory).
fn rejected(s: &Status) -> u64 {
    s.frames_rejected
        .saturating_add(s.batches_rejected)
        .saturating_add(s.tasks_rejected)
        .saturating_add(s.robot_states_rejected)
}

fn reasons_nonzero(by_reason: &[u64; shm_types::limits::REASON_COUNT]) -> String {
    let parts: Vec<String> = DecisionReason::ALL
        .iter()
        .filter(|r| by_reason[**r as usize] > 0)
        .map(|r| format!("{} {}", r.name(), by_reason[*r as usize]))
        .collect();
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", ")
    }
}

fn state_name(code: u32) -> String {
    DaemonState::from_u32(code).map_or_else(|| format!("state {code}"), |s| s.name().into())
}

fn log_state_name(code: u32) -> String {
    LogState::from_u32(code).map_or_else(|| format!("log state {code}"), |s| s.name().into())
}

fn plugin_status_name(code: u32) -> String {
    PluginStatus::from_u32(code).map_or_else(|| format!("status {code}"), |s| s.name().into())
}

fn refusal_name(code: u32) -> String {
    match RefusalReason::from_code(code) {
        Some(r) => r.name().into(),
        None if code == 0 => "none".into(),
        None => format!("code {code}"),
    }
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::header::{MessageHeader, MessageKind};

    fn status(state: DaemonState, log: LogState) -> Status {
        let mut s: Status = shm_types::wire::boxed_zeroed::<Status>()
            .as_ref()
            .to_owned();
        s.header = MessageHeader::new(MessageKind::Status, 7, 5_000_000_000);
        s.state = state as u32;
        s.log_state = log as u32;
        s
    }

    fn robot(plugin: PluginStatus) -> RobotState {
        let mut r: RobotState = shm_types::wire::boxed_zeroed::<RobotState>()
            .as_ref()
            .to_owned();
        r.plugin_status = plugin as u32;
        r
    }

    const EXPECT: Expectations = Expectations {
        max_status_age_ns: 3_000_000_000,
        require_plugin: false,
    };

    fn fresh<T>(message: T) -> Option<Received<T>> {
        Some(Received {
            message,
            age_ns: 100_000_000,
        })
    }

    #[test]
    fn a_fresh_status_of_a_serving_daemon_is_healthy() {
        for state in [DaemonState::Ready, DaemonState::WaitingForContext] {
            for log in [LogState::Writing, LogState::Off] {
                let snap = Snapshot {
                    status: fresh(status(state, log)),
                    robot: None,
                };
                assert_eq!(judge(&snap, &EXPECT), Health::Serving, "{state:?} {log:?}");
            }
        }
    }

    #[test]
    fn no_status_or_an_old_one_is_no_daemon() {
        let none = Snapshot {
            status: None,
            robot: fresh(robot(PluginStatus::Tracking)),
        };
        assert_eq!(judge(&none, &EXPECT).exit_code(), 1);
        let old = Snapshot {
            status: Some(Received {
                message: status(DaemonState::Ready, LogState::Writing),
                age_ns: 3_000_000_001,
            }),
            robot: None,
        };
        let health = judge(&old, &EXPECT);
        assert_eq!(health.exit_code(), 1, "{health:?}");
        assert!(health.reasons()[0].contains("3.0 s old"), "{health:?}");
    }

    #[test]
    fn a_log_not_writing_or_a_daemon_not_serving_is_degraded() {
        for (state, log, needle) in [
            (DaemonState::Ready, LogState::NoFile, "decision log no_file"),
            (DaemonState::Ready, LogState::Failed, "decision log failed"),
            (
                DaemonState::ShuttingDown,
                LogState::Writing,
                "daemon shutting_down",
            ),
            (DaemonState::Starting, LogState::Writing, "daemon starting"),
        ] {
            let snap = Snapshot {
                status: fresh(status(state, log)),
                robot: None,
            };
            let health = judge(&snap, &EXPECT);
            assert_eq!(health.exit_code(), 3, "{health:?}");
            assert!(
                render_report("d", &snap, &health).contains(needle),
                "{health:?}"
            );
        }
        let mut unknown = status(DaemonState::Ready, LogState::Writing);
        unknown.log_state = 9;
        let snap = Snapshot {
            status: fresh(unknown),
            robot: None,
        };
        assert_eq!(judge(&snap, &EXPECT).exit_code(), 3);
    }

    #[test]
    fn a_required_plugin_must_publish_and_not_hold_stale() {
        let expect = Expectations {
            require_plugin: true,
            ..EXPECT
        };
        let serving = || fresh(status(DaemonState::Ready, LogState::Writing));
        let cases = [
            (None, Some("no robot state")),
            (
                fresh(robot(PluginStatus::HoldingStale)),
                Some("holding_stale"),
            ),
            (fresh(robot(PluginStatus::NoState)), Some("no_state")),
            (
                Some(Received {
                    message: robot(PluginStatus::Tracking),
                    age_ns: PLUGIN_STALE_NS + 1,
                }),
                Some("stopped publishing"),
            ),
            (fresh(robot(PluginStatus::Tracking)), None),
            (fresh(robot(PluginStatus::HoldingEnd)), None),
            (fresh(robot(PluginStatus::NoTrajectory)), None),
        ];
        for (robot, needle) in cases {
            let snap = Snapshot {
                status: serving(),
                robot,
            };
            let health = judge(&snap, &expect);
            match needle {
                None => assert_eq!(health, Health::Serving),
                Some(n) => assert!(
                    health.exit_code() == 3 && health.reasons().iter().any(|r| r.contains(n)),
                    "{health:?}"
                ),
            }
            // Without the requirement the plugin never matters.
            assert_eq!(judge(&snap, &EXPECT), Health::Serving);
        }
    }

    #[test]
    fn the_watch_line_counts_since_the_previous_status() {
        let mut before = status(DaemonState::Ready, LogState::Writing);
        before.decisions_published = 10;
        before.decisions_by_reason[DecisionReason::Best as usize] = 9;
        before.decisions_by_reason[DecisionReason::FallbackDeadline as usize] = 1;
        before.batches_rejected = 2;
        let mut now = before;
        now.header.seq = 8;
        now.decisions_published = 14;
        now.decisions_by_reason[DecisionReason::Best as usize] = 12;
        now.decisions_by_reason[DecisionReason::FallbackDeadline as usize] = 2;
        now.batches_rejected = 5;
        let mut r = robot(PluginStatus::Tracking);
        r.refusals = 4;
        r.last_refusal_code = RefusalReason::Late as u32;
        let snap = Snapshot {
            status: fresh(now),
            robot: fresh(r),
        };
        let line = render_line(Some(&before), &snap);
        assert!(
            line.contains("decisions +4 (best 3, fallback_deadline 1)"),
            "{line}"
        );
        assert!(line.contains("rejected +3"), "{line}");
        assert!(
            line.contains("plugin tracking refusals 4 (last late)"),
            "{line}"
        );
        // The first line counts from zero.
        assert!(render_line(None, &snap).contains("decisions +14"));
    }

    #[test]
    fn a_kept_robot_state_grows_old_until_the_plugin_counts_as_stopped() {
        let expect = Expectations {
            require_plugin: true,
            ..EXPECT
        };
        let mut s = status(DaemonState::Ready, LogState::Writing);
        s.header.stamp_ns = 10_000_000_000;
        let mut r = robot(PluginStatus::Tracking);
        r.header.stamp_ns = 8_000_000_000;
        // Received at 8.005 s; judged at 10.0 s with only the status renewed since.
        let snap = Snapshot {
            status: fresh(s),
            robot: Some(Received {
                message: r,
                age_ns: 5_000_000,
            }),
        }
        .aged_to(10_000_000_000);
        assert_eq!(snap.robot.unwrap().age_ns, 2_000_000_000);
        let health = judge(&snap, &expect);
        assert!(
            health.exit_code() == 3
                && health
                    .reasons()
                    .iter()
                    .any(|r| r.contains("stopped publishing")),
            "{health:?}"
        );
        assert!(render_line(None, &snap).contains(" stale"));
    }

    #[test]
    fn counters_near_their_limit_do_not_overflow_the_watch_line() {
        let mut s = status(DaemonState::Ready, LogState::Writing);
        s.frames_rejected = u64::MAX;
        s.batches_rejected = u64::MAX;
        let snap = Snapshot {
            status: fresh(s),
            robot: None,
        };
        assert!(render_line(None, &snap).contains(&format!("rejected +{}", u64::MAX)));
    }

    #[test]
    fn the_json_carries_the_log_encoding_and_the_code_names() {
        let mut s = status(DaemonState::Ready, LogState::Writing);
        s.decisions_by_reason[DecisionReason::BestDegraded as usize] = 3;
        let mut r = robot(PluginStatus::HoldingEnd);
        r.last_refusal_code = RefusalReason::OffGrid as u32;
        let snap = Snapshot {
            status: fresh(s),
            robot: fresh(r),
        };
        let health = judge(&snap, &EXPECT);
        let v = to_json("lab", &snap, &health);
        assert_eq!(v["health"], "serving");
        assert_eq!(v["domain"], "lab");
        assert_eq!(v["status"]["state"], "ready");
        assert_eq!(v["status"]["seq"], 7);
        assert_eq!(v["status"]["decisions_by_reason"]["best_degraded"], 3);
        assert_eq!(v["robot_state"]["plugin_status_name"], "holding_end");
        assert_eq!(v["robot_state"]["last_refusal_name"], "off_grid");
        assert_eq!(v["status_age_ms"], 100.0);
        let none = Snapshot {
            status: None,
            robot: None,
        };
        let v = to_json("lab", &none, &judge(&none, &EXPECT));
        assert_eq!(v["health"], "no_daemon");
        assert!(v["status"].is_null() && v["robot_state"].is_null());
    }
}
