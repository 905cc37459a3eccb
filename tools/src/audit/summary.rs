//! `weaver-audit summary`: decision statistics over one or more log files.

use std::collections::BTreeMap;

use serde::Serialize;
use shm_types::DecisionReason;

use super::digest::{DecisionDigest, DigestedLog};

/// p50/p99/max of a sample [ms], nearest-rank percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub count: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Nearest-rank percentile `p` (0–100] of sorted `values`.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl Spread {
    /// `None` for an empty sample.
    pub fn of(mut values: Vec<f64>) -> Option<Spread> {
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        Some(Spread {
            count: values.len(),
            p50: percentile(&values, 50.0),
            p99: percentile(&values, 99.0),
            max: values[values.len() - 1],
        })
    }
}

/// One trial's decisions (records grouped by `trial_id`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrialSummary {
    /// Published decisions.
    pub decisions: u64,
    /// Published decisions that were the model's choice (`best`, `best_degraded`).
    pub model_choices: u64,
    /// Published decisions per chosen index.
    pub chosen_index_histogram: BTreeMap<u32, u64>,
    /// Batch sequence numbers of the first and last decision.
    pub first_batch_seq: u64,
    pub last_batch_seq: u64,
}

/// Statistics over every decision record of the files.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub files: usize,
    /// Decision records (published and late results).
    pub decisions: u64,
    /// Records that were published (not late results).
    pub published: u64,
    /// Compute results that arrived after the fallback was sent.
    pub late_results: u64,
    /// Published decisions per reason name.
    pub reasons: BTreeMap<String, u64>,
    /// Published with `published_ns ≤ deadline_ns`, over published.
    pub on_time_rate: Option<f64>,
    /// Published after the deadline.
    pub deadline_misses: u64,
    /// Receive-to-publish latency [ms].
    pub publish_latency_ms: Option<Spread>,
    /// Compute start-to-end [ms] of every record that computed.
    pub compute_ms: Option<Spread>,
    /// Published decisions per chosen index.
    pub chosen_index_histogram: BTreeMap<u32, u64>,
    /// Best minus second-best advantage [unitless], over records with ≥ 2 evaluated candidates.
    pub advantage_margin: Option<Spread>,
    pub advantage_margin_min: Option<f64>,
    /// Records the logger refused because its queues were full, per kind: the last
    /// `/log/stats` of each session (the counters are cumulative over a session and start again
    /// with the next daemon run), summed over the sessions.
    pub log_dropped: BTreeMap<String, u64>,
    /// Records the logger lost to I/O failures, per kind (same source; older logs lack it).
    pub log_lost: BTreeMap<String, u64>,
    /// Of `log_lost`, those written into a file the logger then abandoned after a write error.
    pub log_abandoned: BTreeMap<String, u64>,
    /// Messages per topic over all files.
    pub topic_counts: BTreeMap<String, u64>,
    /// Files whose reading stopped early (lenient reads only).
    pub torn_files: Vec<String>,
    /// Per trial (`LatentFrame::trial_id` of the context; 0 = unmarked), published decisions.
    pub trials: BTreeMap<u64, TrialSummary>,
}

/// Sum of counters read from a file, saturating at `u64::MAX` (a corrupt or hostile value must
/// not overflow it: a panic in a debug build, a wrapped count in release).
pub fn saturating_sum<'a>(values: impl IntoIterator<Item = &'a u64>) -> u64 {
    values.into_iter().fold(0u64, |a, v| a.saturating_add(*v))
}

/// Computes the summary of `logs` (their decisions digested as read: no record is held).
pub fn summarize(logs: &[DigestedLog]) -> Summary {
    let records: Vec<&DecisionDigest> = DigestedLog::all(logs).collect();
    let published: Vec<&DecisionDigest> = records
        .iter()
        .copied()
        .filter(|r| r.is_published())
        .collect();
    let mut reasons = BTreeMap::new();
    for r in &published {
        let name = r.reason().map_or("unknown", DecisionReason::name);
        *reasons.entry(name.to_string()).or_insert(0) += 1;
    }
    let misses = published
        .iter()
        .filter(|r| r.published_ns > r.deadline_ns)
        .count() as u64;
    let mut histogram = BTreeMap::new();
    for r in &published {
        *histogram.entry(r.chosen_index).or_insert(0) += 1;
    }
    let mut trials: BTreeMap<u64, TrialSummary> = BTreeMap::new();
    for r in &published {
        let t = trials.entry(r.trial_id).or_default();
        if t.decisions == 0 {
            t.first_batch_seq = r.batch_seq;
        }
        t.decisions += 1;
        t.last_batch_seq = r.batch_seq;
        if r.reason().is_some_and(|x| x.is_model_choice()) {
            t.model_choices += 1;
        }
        *t.chosen_index_histogram.entry(r.chosen_index).or_insert(0) += 1;
    }
    let ms = |ns: u64| ns as f64 * 1e-6;
    let margins: Vec<f64> = records
        .iter()
        .filter_map(|r| r.advantage_margin)
        .map(f64::from)
        .collect();
    let files: Vec<_> = logs.iter().map(|l| &l.file).collect();
    let mut topic_counts = BTreeMap::new();
    for f in &files {
        for (t, n) in &f.topic_counts {
            *topic_counts.entry(t.clone()).or_insert(0) += n;
        }
    }
    Summary {
        files: files.len(),
        decisions: records.len() as u64,
        published: published.len() as u64,
        late_results: records.iter().filter(|r| r.late).count() as u64,
        reasons,
        on_time_rate: (!published.is_empty())
            .then(|| (published.len() as u64 - misses) as f64 / published.len() as f64),
        deadline_misses: misses,
        publish_latency_ms: Spread::of(
            published
                .iter()
                .filter_map(|r| r.latency_ns)
                .map(ms)
                .collect(),
        ),
        compute_ms: Spread::of(
            records
                .iter()
                .filter(|r| r.compute_start_ns != 0 && r.compute_end_ns >= r.compute_start_ns)
                .map(|r| ms(r.compute_end_ns - r.compute_start_ns))
                .collect(),
        ),
        chosen_index_histogram: histogram,
        advantage_margin_min: margins.iter().copied().min_by(f64::total_cmp),
        advantage_margin: Spread::of(margins),
        log_dropped: session_log_counts(&files, "dropped"),
        log_lost: session_log_counts(&files, "lost"),
        log_abandoned: session_log_counts(&files, "abandoned"),
        topic_counts,
        torn_files: files
            .iter()
            .filter(|f| f.tail_error.is_some())
            .map(|f| {
                f.path
                    .as_ref()
                    .map_or("<memory>".into(), |p| p.display().to_string())
            })
            .collect(),
        trials,
    }
}

/// Trials listed one per line by [`render`]; the rest are counted (all are in the JSON summary).
pub const TRIAL_LINES: usize = 50;

fn spread_line(name: &str, unit: &str, s: &Option<Spread>) -> String {
    match s {
        Some(s) => format!(
            "{name}: p50 {:.3} {unit}, p99 {:.3} {unit}, max {:.3} {unit} (n = {})",
            s.p50, s.p99, s.max, s.count
        ),
        None => format!("{name}: no samples"),
    }
}

/// Human-readable report.
pub fn render(s: &Summary) -> String {
    let mut out = String::new();
    let mut line = |l: String| {
        out.push_str(&l);
        out.push('\n');
    };
    line(format!("files: {}", s.files));
    line(format!(
        "decisions: {} records, {} published, {} late results",
        s.decisions, s.published, s.late_results
    ));
    for (reason, n) in &s.reasons {
        line(format!("  {reason}: {n}"));
    }
    match s.on_time_rate {
        Some(rate) => line(format!(
            "on time: {:.2} % ({} deadline misses)",
            rate * 100.0,
            s.deadline_misses
        )),
        None => line("on time: no published decisions".into()),
    }
    line(spread_line("publish latency", "ms", &s.publish_latency_ms));
    line(spread_line("compute", "ms", &s.compute_ms));
    line(format!(
        "chosen index: {}",
        s.chosen_index_histogram
            .iter()
            .map(|(i, n)| format!("{i}:{n}"))
            .collect::<Vec<_>>()
            .join(" ")
    ));
    line(spread_line(
        "advantage margin (best - second)",
        "",
        &s.advantage_margin,
    ));
    if let Some(min) = s.advantage_margin_min {
        line(format!("  smallest margin: {min:e}"));
    }
    let lost = saturating_sum(s.log_lost.values());
    if lost > 0 {
        let abandoned = saturating_sum(s.log_abandoned.values());
        line(format!(
            "log records lost to I/O failures: {lost} {:?} ({abandoned} of them in abandoned files)",
            s.log_lost
        ));
    }
    let dropped = saturating_sum(s.log_dropped.values());
    line(format!(
        "log records dropped (queue full): {dropped}{}",
        if dropped > 0 {
            format!(" {:?}", s.log_dropped)
        } else {
            String::new()
        }
    ));
    line("messages:".into());
    for (topic, n) in &s.topic_counts {
        line(format!("  {topic}: {n}"));
    }
    for f in &s.torn_files {
        line(format!("warning: {f} ended early (torn tail)"));
    }
    line(format!("trials: {}", s.trials.len()));
    for (id, t) in s.trials.iter().take(TRIAL_LINES) {
        line(format!(
            "  trial {id}: {} decisions ({} model choices), batches {}..={}, chosen {}",
            t.decisions,
            t.model_choices,
            t.first_batch_seq,
            t.last_batch_seq,
            t.chosen_index_histogram
                .iter()
                .map(|(i, n)| format!("{i}:{n}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
    }
    if s.trials.len() > TRIAL_LINES {
        line(format!(
            "  … {} more trials (weaver-audit summary --json lists all)",
            s.trials.len() - TRIAL_LINES
        ));
    }
    out
}

/// Per-kind counters `key` of `/log/stats`, summed over the sessions (`weaver.log` metadata
/// `session`; files without one count as one session each): each session's newest file that has
/// stats (highest `file_index`, later in `files` on a tie) gives its cumulative counts.
fn session_log_counts(files: &[&weaver_log::read::LogFile], key: &str) -> BTreeMap<String, u64> {
    let mut newest: BTreeMap<String, (u32, &serde_json::Value)> = BTreeMap::new();
    for (i, f) in files.iter().enumerate() {
        let Some(stats) = f.last_log_stats.as_ref() else {
            continue;
        };
        let session = f
            .session()
            .map_or_else(|| format!("<file {i}>"), str::to_string);
        let index = f.file_index().unwrap_or(0);
        match newest.get(&session) {
            Some((seen, _)) if *seen > index => {}
            _ => {
                newest.insert(session, (index, stats));
            }
        }
    }
    let mut sum = BTreeMap::new();
    for (_, stats) in newest.values() {
        if let Some(m) = stats[key].as_object() {
            for (k, v) in m {
                // The file's numbers: a hostile or corrupt u64::MAX must not overflow the sum.
                let entry = sum.entry(k.clone()).or_insert(0u64);
                *entry = entry.saturating_add(v.as_u64().unwrap_or(0));
            }
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    /// File `index` of `session` whose last `/log/stats` lost `dropped` decisions to a full queue
    /// and `abandoned` to an abandoned file.
    fn file(session: &str, index: u32, dropped: u64, abandoned: u64) -> DigestedLog {
        let mut log = DigestedLog::default();
        log.file.metadata.push((
            "weaver.log".into(),
            [
                ("session".to_string(), session.to_string()),
                ("file_index".to_string(), index.to_string()),
            ]
            .into_iter()
            .collect(),
        ));
        log.file.last_log_stats = Some(serde_json::json!({
            "dropped": {"decisions": dropped, "frames": 0},
            "lost": {"decisions": abandoned},
            "abandoned": {"decisions": abandoned},
        }));
        log
    }

    // `/var/log/weaver` after a restart: session A lost 40 records, its second file's stats are
    // the cumulative ones; session B lost none. The summary counts A's losses once and B's too.
    #[test]
    fn log_losses_of_every_session_are_summed() {
        let logs = [file("a", 0, 10, 0), file("a", 1, 40, 3), file("b", 0, 0, 0)];
        let s = summarize(&logs);
        assert_eq!(s.log_dropped["decisions"], 40);
        assert_eq!(s.log_abandoned["decisions"], 3);
        let text = render(&s);
        assert!(
            text.contains("log records dropped (queue full): 40"),
            "{text}"
        );
        assert!(text.contains("3 of them in abandoned files"), "{text}");
        // The files' order does not matter: each session's newest file counts.
        let logs = [file("a", 1, 40, 3), file("b", 0, 5, 0), file("a", 0, 10, 0)];
        assert_eq!(summarize(&logs).log_dropped["decisions"], 45);
    }

    // A hostile or corrupt `/log/stats` (u64::MAX dropped in one session, 1 in another): the
    // sum overflowed, a panic in a debug build and "dropped: 0" in release.
    #[test]
    fn counters_read_from_files_saturate_instead_of_overflowing() {
        let logs = [file("a", 0, u64::MAX, u64::MAX), file("b", 0, 1, 1)];
        let s = summarize(&logs);
        assert_eq!(s.log_dropped["decisions"], u64::MAX);
        let text = render(&s);
        assert!(
            text.contains(&format!("log records dropped (queue full): {}", u64::MAX)),
            "{text}"
        );
    }
}
