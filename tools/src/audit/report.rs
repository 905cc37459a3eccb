//! `weaver-audit report DIR -o report.html`: one self-contained HTML page per daemon run
//! (session): summary tables, the latency-vs-deadline, advantage and fallback charts (inline SVG)
//! and the outcome of every trial when the log carries trial ids. No scripts, no external
//! resources: the file opens anywhere, offline.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use shm_types::DecisionReason;
use weaver_log::read::LogFile;

use super::digest::DigestedLog;
use super::plot::{chart_svg, Chart, PlotData};
use super::summary::{summarize, Spread, Summary};
use super::AuditError;

/// Session id of a file (`weaver.log` metadata `session`), `"unknown"` without one.
pub fn session_of(file: &LogFile) -> String {
    file.session().unwrap_or("unknown").to_string()
}

/// Groups files by daemon run (session), in file order within each.
pub fn sessions(logs: Vec<DigestedLog>) -> BTreeMap<String, Vec<DigestedLog>> {
    let mut out: BTreeMap<String, Vec<DigestedLog>> = BTreeMap::new();
    for l in logs {
        out.entry(session_of(&l.file)).or_default().push(l);
    }
    out
}

/// Where the page of `session` goes: `output` itself for a single run, else
/// `<stem>-<session>.html` beside it.
pub fn output_for(output: &Path, session: &str, runs: usize) -> PathBuf {
    if runs <= 1 {
        return output.to_path_buf();
    }
    let stem = output
        .file_stem()
        .map_or("report".into(), |s| s.to_string_lossy().into_owned());
    let safe: String = session
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    output.with_file_name(format!("{stem}-{safe}.html"))
}

/// The outcome of one trial (episode).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialOutcome {
    pub trial_id: u64,
    pub published: u64,
    pub model_choices: u64,
    pub fallbacks: u64,
    pub deadline_misses: u64,
    /// Mean advantage of the chosen candidate over the model's choices [unitless].
    pub mean_chosen_advantage: Option<f64>,
    /// First and last batch received [s since the session's first batch].
    pub span_s: (f64, f64),
}

/// Per-trial outcomes of the published decisions, by each record's own `trial_id`; empty when
/// no decision has a non-zero trial.
pub fn trial_outcomes(logs: &[DigestedLog]) -> Vec<TrialOutcome> {
    if DigestedLog::all(logs).all(|r| r.trial_id == 0) {
        return Vec::new();
    }
    let records: Vec<_> = DigestedLog::all(logs)
        .filter(|r| r.is_published())
        .collect();
    let t0 = records.iter().map(|r| r.received_ns).min().unwrap_or(0);
    let secs = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
    let mut by_trial: BTreeMap<u64, (TrialOutcome, f64, u64)> = BTreeMap::new();
    for r in records {
        let trial = r.trial_id;
        let t = secs(r.received_ns);
        let (o, sum, n) = by_trial.entry(trial).or_insert_with(|| {
            (
                TrialOutcome {
                    trial_id: trial,
                    published: 0,
                    model_choices: 0,
                    fallbacks: 0,
                    deadline_misses: 0,
                    mean_chosen_advantage: None,
                    span_s: (t, t),
                },
                0.0,
                0,
            )
        });
        o.published += 1;
        o.span_s = (o.span_s.0.min(t), o.span_s.1.max(t));
        if r.published_ns > r.deadline_ns {
            o.deadline_misses += 1;
        }
        if r.reason().is_some_and(DecisionReason::is_model_choice) {
            o.model_choices += 1;
            if let Some(&a) = r.advantages().get(r.chosen_index as usize) {
                if a.is_finite() {
                    *sum += f64::from(a);
                    *n += 1;
                }
            }
        } else {
            o.fallbacks += 1;
        }
    }
    by_trial
        .into_values()
        .map(|(mut o, sum, n)| {
            o.mean_chosen_advantage = (n > 0).then(|| sum / n as f64);
            o
        })
        .collect()
}

/// HTML-escapes text for element content and attribute values.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn spread_cells(s: &Option<Spread>) -> String {
    match s {
        Some(s) => format!(
            "<td>{:.3}</td><td>{:.3}</td><td>{:.3}</td><td>{}</td>",
            s.p50, s.p99, s.max, s.count
        ),
        None => "<td colspan=\"4\">no samples</td>".into(),
    }
}

fn table(out: &mut String, id: &str, head: &[&str], rows: &[Vec<String>]) {
    let _ = write!(out, "<table id=\"{id}\"><thead><tr>");
    for h in head {
        let _ = write!(out, "<th>{}</th>", esc(h));
    }
    out.push_str("</tr></thead><tbody>");
    for row in rows {
        out.push_str("<tr>");
        for cell in row {
            let _ = write!(out, "<td>{}</td>", esc(cell));
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table>\n");
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1240px}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}.chart svg{max-width:100%;height:auto}\
.warn{color:#a00}.note{color:#555}";

/// The HTML page of one run (`files` of one session, in order).
pub fn render_html(session: &str, logs: &[DigestedLog]) -> Result<String, AuditError> {
    let summary: Summary = summarize(logs);
    let outcomes = trial_outcomes(logs);
    let mut out = String::new();
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>weaver run {s}</title><style>{STYLE}</style></head><body>\n\
         <h1>weaver decision log: run {s}</h1>\n",
        s = esc(session)
    );
    // --- run -----------------------------------------------------------------------------
    let mut run_rows: Vec<Vec<String>> = Vec::new();
    for l in logs {
        let f = &l.file;
        let name = f
            .path
            .as_ref()
            .and_then(|p| p.file_name())
            .map_or("<memory>".into(), |n| n.to_string_lossy().into_owned());
        run_rows.push(vec![
            name,
            l.decisions.len().to_string(),
            f.tail_error.clone().unwrap_or_else(|| "complete".into()),
        ]);
    }
    out.push_str("<h2>Files</h2>\n");
    table(
        &mut out,
        "files",
        &["file", "decision records", "state"],
        &run_rows,
    );
    let context: Vec<Vec<String>> = logs
        .first()
        .into_iter()
        .flat_map(|l| l.file.metadata.iter())
        .flat_map(|(name, m)| {
            m.iter()
                .map(move |(k, v)| vec![format!("{name}.{k}"), v.clone()])
        })
        .collect();
    if !context.is_empty() {
        table(&mut out, "metadata", &["metadata", "value"], &context);
    }
    // --- summary -------------------------------------------------------------------------
    out.push_str("<h2>Summary</h2>\n");
    let on_time = summary
        .on_time_rate
        .map_or("no published decisions".into(), |r| {
            format!("{:.2} %", r * 100.0)
        });
    table(
        &mut out,
        "summary",
        &["", "value"],
        &[
            vec!["decision records".into(), summary.decisions.to_string()],
            vec!["published".into(), summary.published.to_string()],
            vec![
                "late results (after the fallback)".into(),
                summary.late_results.to_string(),
            ],
            vec!["on time".into(), on_time],
            vec![
                "deadline misses".into(),
                summary.deadline_misses.to_string(),
            ],
            vec![
                "log records dropped (queue full)".into(),
                super::summary::saturating_sum(summary.log_dropped.values()).to_string(),
            ],
            vec![
                "log records lost (I/O failure)".into(),
                super::summary::saturating_sum(summary.log_lost.values()).to_string(),
            ],
        ],
    );
    let _ = writeln!(
        out,
        "<table id=\"timing\"><thead><tr><th>[ms]</th><th>p50</th><th>p99</th><th>max</th><th>n</th>\
         </tr></thead><tbody><tr><td>publish latency</td>{}</tr><tr><td>compute</td>{}</tr>\
         <tr><td>advantage margin (best - second, unitless)</td>{}</tr></tbody></table>",
        spread_cells(&summary.publish_latency_ms),
        spread_cells(&summary.compute_ms),
        spread_cells(&summary.advantage_margin)
    );
    let reasons: Vec<Vec<String>> = summary
        .reasons
        .iter()
        .map(|(r, n)| vec![r.clone(), n.to_string()])
        .collect();
    table(&mut out, "reasons", &["reason", "decisions"], &reasons);
    let chosen: Vec<Vec<String>> = summary
        .chosen_index_histogram
        .iter()
        .map(|(i, n)| vec![i.to_string(), n.to_string()])
        .collect();
    table(&mut out, "chosen", &["chosen index", "decisions"], &chosen);
    let topics: Vec<Vec<String>> = summary
        .topic_counts
        .iter()
        .map(|(t, n)| vec![t.clone(), n.to_string()])
        .collect();
    table(&mut out, "topics", &["topic", "messages"], &topics);
    for f in &summary.torn_files {
        let _ = writeln!(
            out,
            "<p class=\"warn\">{} ended early (torn tail)</p>",
            esc(f)
        );
    }
    // --- charts --------------------------------------------------------------------------
    out.push_str("<h2>Charts</h2>\n");
    match PlotData::from_logs(logs) {
        Ok(d) => {
            for (id, chart) in [
                ("latency", Chart::Latency),
                ("advantages", Chart::Advantages),
                ("fallbacks", Chart::Fallbacks),
            ] {
                let svg = chart_svg(&d, chart, (1200, 420))?;
                let _ = writeln!(out, "<div class=\"chart\" id=\"chart-{id}\">{svg}</div>");
            }
        }
        Err(e) => {
            let _ = writeln!(
                out,
                "<p class=\"warn\">no charts: {}</p>",
                esc(&e.to_string())
            );
        }
    }
    // --- trials --------------------------------------------------------------------------
    out.push_str("<h2>Trials</h2>\n");
    if outcomes.is_empty() {
        out.push_str(
            "<p class=\"note\" id=\"no-trials\">This log has no trial ids (no decision summary \
             carries a non-zero <code>trial_id</code>).</p>\n",
        );
    } else {
        let rows: Vec<Vec<String>> = outcomes
            .iter()
            .map(|o| {
                vec![
                    o.trial_id.to_string(),
                    o.published.to_string(),
                    o.model_choices.to_string(),
                    o.fallbacks.to_string(),
                    o.deadline_misses.to_string(),
                    o.mean_chosen_advantage
                        .map_or("-".into(), |a| format!("{a:.4}")),
                    format!("{:.2} .. {:.2}", o.span_s.0, o.span_s.1),
                ]
            })
            .collect();
        table(
            &mut out,
            "trials",
            &[
                "trial",
                "decisions",
                "model choices",
                "fallbacks",
                "deadline misses",
                "mean chosen advantage",
                "batches received [s]",
            ],
            &rows,
        );
    }
    out.push_str("</body></html>\n");
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use weaver_log::{boxed_zeroed, DecisionRecord};

    fn record(
        batch_seq: u64,
        reason: DecisionReason,
        chosen: u32,
        advantage: f32,
    ) -> Box<DecisionRecord> {
        let mut r = boxed_zeroed::<DecisionRecord>();
        r.batch_seq = batch_seq;
        r.received_ns = 1_000_000_000 * batch_seq;
        r.deadline_ns = r.received_ns + 100_000_000;
        r.published_ns = r.received_ns
            + if batch_seq == 3 {
                200_000_000
            } else {
                10_000_000
            };
        r.reason = reason as u32;
        r.chosen_index = chosen;
        r.n_candidates = 2;
        r.evaluated_candidates = 2;
        r.advantages[..2].copy_from_slice(&[0.0, advantage]);
        r
    }

    fn log_in_trials(trial_of: impl Fn(u64) -> u64) -> DigestedLog {
        let mut decisions = vec![
            record(1, DecisionReason::Best, 1, 0.5),
            record(2, DecisionReason::Best, 1, 0.25),
            record(3, DecisionReason::FallbackDeadline, 0, 0.0),
            record(4, DecisionReason::Best, 1, 1.0),
        ];
        for r in &mut decisions {
            r.trial_id = trial_of(r.batch_seq);
        }
        DigestedLog::of(LogFile {
            decisions,
            ..LogFile::default()
        })
    }

    fn log() -> DigestedLog {
        log_in_trials(|_| 0)
    }

    #[test]
    fn trials_group_decisions_by_the_records_trial_id() {
        let o = trial_outcomes(&[log_in_trials(|b| if b <= 2 { 7 } else { 8 })]);
        assert_eq!(o.len(), 2);
        assert_eq!(
            (
                o[0].trial_id,
                o[0].published,
                o[0].model_choices,
                o[0].fallbacks
            ),
            (7, 2, 2, 0)
        );
        assert_eq!(o[0].mean_chosen_advantage, Some(0.375));
        assert_eq!(
            (o[1].trial_id, o[1].fallbacks, o[1].deadline_misses),
            (8, 1, 1)
        );
        assert_eq!(o[1].mean_chosen_advantage, Some(1.0));
        assert_eq!(o[1].span_s, (2.0, 3.0));
    }

    #[test]
    fn no_trial_ids_means_no_trial_table() {
        assert!(trial_outcomes(&[log()]).is_empty());
        let html = render_html("s", &[log()]).unwrap();
        assert!(html.contains("id=\"no-trials\""));
        assert!(!html.contains("id=\"trials\""));
    }

    #[test]
    fn html_is_escaped_and_has_every_section() {
        let html = render_html("<run&1>", &[log()]).unwrap();
        assert!(html.contains("run &lt;run&amp;1&gt;"));
        for id in [
            "summary",
            "timing",
            "reasons",
            "chosen",
            "chart-latency",
            "chart-advantages",
            "chart-fallbacks",
        ] {
            assert!(html.contains(&format!("id=\"{id}\"")), "{id}");
        }
        assert_eq!(html.matches("<svg").count(), 3);
        assert!(!html.contains("<script"), "self-contained, no scripts");
        assert!(html.contains("fallback_deadline"));
    }

    #[test]
    fn several_runs_get_one_file_each() {
        let out = Path::new("/x/report.html");
        assert_eq!(output_for(out, "a", 1), out);
        assert_eq!(
            output_for(out, "2026-01-02T03:04:05Z", 2),
            Path::new("/x/report-2026-01-02T03_04_05Z.html")
        );
    }
}
