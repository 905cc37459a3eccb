//! One result row per scenario, printed as a Markdown table and saved as JSON.

use crate::sim::stats::DecisionStats;

/// The outcome of one scenario.
#[derive(Debug, Clone, Default)]
pub struct Row {
    pub scenario: String,
    /// Each batch's deadline after its stamp [ms].
    pub deadline_ms: f64,
    /// Decisions received by the simulator(s), with latency and slack samples.
    pub stats: DecisionStats,
    /// Batches without a decision while a daemon was up (must be 0).
    pub lost: u64,
    /// Batches sent while the daemon was down (daemon-restart only; not a failure).
    pub lost_daemon_down: u64,
    /// Log records dropped by full queues (all kinds) and of those decision records.
    pub log_dropped: u64,
    pub log_dropped_decisions: u64,
    /// Decision records found in the final daemon's MCAP files.
    pub log_records: u64,
    /// Why the log's books do not balance; `None` = nothing handed to the logger is unaccounted for.
    pub log_error: Option<String>,
    /// Resident memory of the (final) daemon at readiness and before its stop [KiB].
    pub rss_start_kib: u64,
    pub rss_end_kib: u64,
    pub panicked: bool,
    /// The scenario's condition did not occur (e.g. no deadline fallback under tight
    /// deadlines on a machine fast enough to compute within them): not a failure, since it can
    /// happen legitimately, but the row then says nothing about that condition.
    pub not_produced: Option<String>,
    /// What makes this row fail; empty = passed.
    pub problems: Vec<String>,
    /// Context for the reader (not failures).
    pub notes: Vec<String>,
}

impl Row {
    pub fn passed(&self) -> bool {
        self.problems.is_empty()
    }

    /// The row as JSON (what `--out/summary.json` holds).
    pub fn to_json(&self) -> serde_json::Value {
        let s = &self.stats;
        let [p50, p99, p999, max] = s.latency_percentiles();
        let (min_slack, min_published_slack) = s.min_slack_ms();
        let kinds = s.malformed_kinds_json();
        serde_json::json!({
            "scenario": self.scenario,
            "deadline_ms": self.deadline_ms,
            "batches": s.batches_sent,
            "malformed": s.malformed_sent,
            "malformed_kinds": kinds,
            "decisions": s.decisions,
            "late": s.late,
            "late_published": s.late_published,
            "unexpected": s.unexpected,
            "foreign": s.foreign,
            "on_time_percent": s.on_time_percent(),
            "fallbacks": s.fallbacks().into_iter().collect::<std::collections::BTreeMap<_, _>>(),
            "latency_ms": {"p50": p50, "p99": p99, "p99_9": p999, "max": max},
            "min_slack_ms": min_slack,
            "min_published_slack_ms": min_published_slack,
            "lost": self.lost,
            "lost_daemon_down": self.lost_daemon_down,
            "log_dropped": self.log_dropped,
            "log_dropped_decisions": self.log_dropped_decisions,
            "log_records": self.log_records,
            "log_ok": self.log_error.is_none(),
            "log_error": self.log_error,
            "rss_start_kib": self.rss_start_kib,
            "rss_end_kib": self.rss_end_kib,
            "panicked": self.panicked,
            "condition_produced": self.not_produced.is_none(),
            "not_produced": self.not_produced,
            "passed": self.passed(),
            "problems": self.problems,
            "notes": self.notes,
        })
    }
}

fn mib(kib: u64) -> String {
    format!("{:.1}", kib as f64 / 1024.0)
}

fn ms(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.1}"))
}

/// The Markdown table of `rows`, then one line per problem, unproduced condition or note.
/// On time and slack are judged at the simulator's receipt; "by stamp" is the daemon's own
/// `published_ns`, which is earlier by the delivery.
pub fn markdown(rows: &[Row]) -> String {
    let mut out = String::new();
    out.push_str(
        "| scenario | batches | decisions | on-time % | late (by stamp) | unexpected | fallbacks \
         | latency p50 / p99 / p99.9 / max [ms] | deadline [ms] | min slack received / by stamp [ms] \
         | log dropped (decisions) | log ok | RSS start → end [MiB] | lost | result |\n",
    );
    out.push_str("|---|---:|---:|---:|---:|---:|---|---|---:|---:|---:|---|---|---:|---|\n");
    for r in rows {
        let s = &r.stats;
        let [p50, p99, p999, max] = s.latency_percentiles();
        let fallbacks = s
            .fallbacks()
            .iter()
            .map(|(n, k)| format!("{}: {k}", n.trim_start_matches("fallback_")))
            .collect::<Vec<_>>()
            .join(", ");
        let (min_slack, min_published_slack) = s.min_slack_ms();
        let lost = if r.lost_daemon_down > 0 {
            format!("{} (+{} while daemon down)", r.lost, r.lost_daemon_down)
        } else {
            r.lost.to_string()
        };
        let result = match (r.passed(), &r.not_produced) {
            (false, _) => "FAIL",
            (true, Some(_)) => "pass, NOT PRODUCED",
            (true, None) => "pass",
        };
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} | {} ({}) | {} | {} | {p50:.1} / {p99:.1} / {p999:.1} / {max:.1} | {:.0} | {} / {} | {} ({}) | {} | {} → {} | {} | {} |\n",
            r.scenario,
            s.batches_sent,
            s.decisions,
            s.on_time_percent(),
            s.late,
            s.late_published,
            s.unexpected,
            if fallbacks.is_empty() { "—".into() } else { fallbacks },
            r.deadline_ms,
            ms(min_slack),
            ms(min_published_slack),
            r.log_dropped,
            r.log_dropped_decisions,
            if r.log_error.is_none() { "yes" } else { "NO" },
            mib(r.rss_start_kib),
            mib(r.rss_end_kib),
            lost,
            result,
        ));
    }
    out.push('\n');
    for r in rows {
        for p in &r.problems {
            out.push_str(&format!("- **{}** FAIL: {p}\n", r.scenario));
        }
        if let Some(why) = &r.not_produced {
            out.push_str(&format!("- **{}** NOT PRODUCED: {why}\n", r.scenario));
        }
        for n in &r.notes {
            out.push_str(&format!("- {}: {n}\n", r.scenario));
        }
    }
    out
}
