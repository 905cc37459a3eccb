//! What weaver-stress learns from the processes it runs: the daemon's `Status` stream (over
//! iceoryx2, like any monitoring client), the simulator's JSON lines (one per decision it
//! received, then a summary) and the daemon's final counters line on stderr.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::{DecisionReason, Status};

use crate::sim::stats::{DecisionStats, DecisionTiming};
use crate::sim::synth::Damage;

type Svc = ipc::Service;

/// A subscriber to the daemon's `Status` stream in one domain.
pub struct StatusWatch {
    _node: Node<Svc>,
    status: Subscriber<Svc, Status, ()>,
    latest: Option<Status>,
}

impl StatusWatch {
    pub fn open(domain: &str) -> Result<StatusWatch, String> {
        let ipc = WeaverIpc::new(domain).map_err(|e| e.to_string())?;
        let node = ipc
            .node::<Svc>("weaver-stress")
            .map_err(|e| e.to_string())?;
        let status = ipc
            .subscriber::<Svc, Status>(&node, Stream::Status)
            .map_err(|e| e.to_string())?;
        Ok(StatusWatch {
            _node: node,
            status,
            latest: None,
        })
    }

    /// The newest status received so far (takes everything queued).
    pub fn latest(&mut self) -> Option<Status> {
        while let Ok(Some(s)) = self.status.receive() {
            if s.validate().is_ok() {
                self.latest = Some(*s);
            }
        }
        self.latest
    }

    /// Waits up to `timeout` for a status from a daemon started at another time than
    /// `not_started_ns` (a fresh daemon after a restart), or until `gave_up()` says to stop.
    pub fn wait_for_daemon(
        &mut self,
        not_started_ns: Option<u64>,
        timeout: Duration,
        mut gave_up: impl FnMut() -> bool,
    ) -> Option<Status> {
        let end = Instant::now() + timeout;
        while Instant::now() < end && !gave_up() {
            if let Some(s) = self.latest() {
                if Some(s.started_ns) != not_started_ns {
                    return Some(s);
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// What a progress line shows of a running daemon: decisions so far, how many carry a model
/// choice, how many were late.
pub fn progress_item(s: &Status) -> String {
    let model_choices: u64 = DecisionReason::ALL
        .iter()
        .filter(|r| r.is_model_choice())
        .map(|&r| s.decisions_by_reason[r as usize])
        .sum();
    format!(
        "{} decisions ({model_choices} model choices), {} late",
        s.decisions_published, s.decisions_late
    )
}

/// One decision as the simulator printed it (`--json`).
#[derive(Debug, Clone, PartialEq)]
pub struct SeenDecision {
    pub batch_seq: u64,
    pub reason: Option<DecisionReason>,
    /// Latency and slacks as the simulator measured them (a slack it did not print is NaN:
    /// late).
    pub timing: DecisionTiming,
}

/// The simulator's final `{"summary": …}` line (the fields weaver-stress uses).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimSummary {
    pub batches: u64,
    pub malformed: u64,
    /// Malformed batches per kind of damage ([`Damage::ALL`] order).
    pub malformed_kinds: [u64; 3],
    pub unexpected: u64,
    pub foreign: u64,
}

/// Everything one simulator process printed.
#[derive(Debug, Clone, Default)]
pub struct SimOutput {
    pub decisions: Vec<SeenDecision>,
    /// `None` if it was killed (or failed) before printing it.
    pub summary: Option<SimSummary>,
}

fn reason_by_name(name: &str) -> Option<DecisionReason> {
    DecisionReason::ALL
        .iter()
        .copied()
        .find(|r| r.name() == name)
}

/// Parses the complete lines of a simulator's stdout (a torn last line of a killed process is
/// ignored; so is any line that is not one of its JSON records).
pub fn parse_sim_output(stdout: &str) -> SimOutput {
    let mut out = SimOutput::default();
    let complete = match stdout.rfind('\n') {
        Some(i) => &stdout[..i],
        None => "",
    };
    for line in complete.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if let Some(s) = v.get("summary") {
            let n = |k: &str| s.get(k).and_then(|x| x.as_u64()).unwrap_or(0);
            let kinds = s.get("malformed_kinds");
            out.summary = Some(SimSummary {
                batches: n("batches"),
                malformed: n("malformed"),
                malformed_kinds: Damage::ALL.map(|k| {
                    kinds
                        .and_then(|m| m.get(k.name()))
                        .and_then(|x| x.as_u64())
                        .unwrap_or(0)
                }),
                unexpected: n("unexpected"),
                foreign: n("foreign"),
            });
        } else if let Some(seq) = v.get("batch_seq").and_then(|x| x.as_u64()) {
            let f = |k: &str| v.get(k).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
            out.decisions.push(SeenDecision {
                batch_seq: seq,
                reason: v
                    .get("reason")
                    .and_then(|x| x.as_str())
                    .and_then(reason_by_name),
                timing: DecisionTiming {
                    latency_ms: f("latency_ms"),
                    slack_ms: f("arrival_slack_ms"),
                    published_slack_ms: f("slack_ms"),
                },
            });
        }
    }
    out
}

/// Decisions seen so far in a simulator's stdout (complete lines only).
pub fn decisions_so_far(stdout: &str) -> usize {
    parse_sim_output(stdout).decisions.len()
}

/// Adds `decisions` to `stats`, late as the simulator counts it (received after the deadline).
pub fn accumulate(stats: &mut DecisionStats, decisions: &[SeenDecision]) {
    for d in decisions {
        stats.record(d.reason, &d.timing);
    }
}

/// Batch seqs in `1..=batches` that got no decision.
pub fn missing_seqs(batches: u64, decisions: &[SeenDecision]) -> Vec<u64> {
    let seen: std::collections::BTreeSet<u64> = decisions.iter().map(|d| d.batch_seq).collect();
    (1..=batches).filter(|s| !seen.contains(s)).collect()
}

/// The counters `weaverd` logs when it stops cleanly (`weaverd stopped decisions=… …`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DaemonFinal {
    pub decisions: u64,
    pub late: u64,
    pub late_results: u64,
    pub batches_rejected: u64,
    /// Log records dropped by full queues, all kinds.
    pub log_dropped: u64,
}

/// Removes ANSI escape sequences (`ESC [ … letter`): tracing colours its output.
pub fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The final counters from a daemon's stderr, if it stopped cleanly.
pub fn daemon_final(stderr: &str) -> Option<DaemonFinal> {
    let text = strip_ansi(stderr);
    let line = text.lines().rev().find(|l| l.contains("weaverd stopped"))?;
    let field = |name: &str| -> Option<u64> {
        let key = format!("{name}=");
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(key.as_str()))
            .and_then(|v| v.parse().ok())
    };
    Some(DaemonFinal {
        decisions: field("decisions")?,
        late: field("late")?,
        late_results: field("late_results")?,
        batches_rejected: field("batches_rejected")?,
        log_dropped: field("log_dropped")?,
    })
}

/// Whether a process's stderr shows a Rust panic.
pub fn panicked(stderr: &str) -> bool {
    stderr.contains("panicked at")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_item_counts_model_choices_of_every_kind() {
        let mut s = shm_types::wire::boxed_zeroed::<Status>();
        s.decisions_published = 9;
        s.decisions_late = 1;
        s.decisions_by_reason[DecisionReason::Best as usize] = 4;
        s.decisions_by_reason[DecisionReason::BestDegraded as usize] = 2;
        s.decisions_by_reason[DecisionReason::FallbackDeadline as usize] = 3;
        assert_eq!(progress_item(&s), "9 decisions (6 model choices), 1 late");
    }

    #[test]
    fn sim_output_with_a_torn_last_line_keeps_only_complete_records() {
        let text = concat!(
            "{\"batch_seq\":1,\"reason\":\"best\",\"latency_ms\":3.5,\"slack_ms\":100.0,\"arrival_slack_ms\":99.0}\n",
            "not json\n",
            "{\"batch_seq\":2,\"reason\":\"fallback_deadline\",\"latency_ms\":9.0,\"slack_ms\":1.0,\"arrival_slack_ms\":-0.5}\n",
            "{\"summary\":{\"batches\":4,\"malformed\":1,\"malformed_kinds\":{\"bad_magic\":1},\"unexpected\":0}}\n",
            "{\"batch_seq\":3,\"rea"
        );
        let out = parse_sim_output(text);
        assert_eq!(out.decisions.len(), 2);
        assert_eq!(
            out.decisions[1].reason,
            Some(DecisionReason::FallbackDeadline)
        );
        assert_eq!(
            out.summary,
            Some(SimSummary {
                batches: 4,
                malformed: 1,
                malformed_kinds: [0, 0, 1],
                unexpected: 0,
                foreign: 0,
            })
        );
        assert_eq!(missing_seqs(4, &out.decisions), vec![3, 4]);
        let mut stats = DecisionStats::default();
        accumulate(&mut stats, &out.decisions);
        // Batch 2 was stamped published in time but reached the simulator after its deadline.
        assert_eq!(
            (stats.decisions, stats.late, stats.late_published),
            (2, 1, 0)
        );
    }

    #[test]
    fn final_counters_are_read_through_ansi_colours() {
        let line = "2026-12-13T11:08:55Z \u{1b}[32m INFO\u{1b}[0m weaverd: weaverd stopped \
                    \u{1b}[3mdecisions\u{1b}[0m\u{1b}[2m=\u{1b}[0m6 late=0 late_results=1 \
                    batches_rejected=2 log_dropped=3\n";
        assert_eq!(
            daemon_final(line),
            Some(DaemonFinal {
                decisions: 6,
                late: 0,
                late_results: 1,
                batches_rejected: 2,
                log_dropped: 3
            })
        );
        assert_eq!(daemon_final("weaverd: error\n"), None);
    }
}
