//! A short `weaver-stress` run: weaverd and weaver-sim as real processes under every fault
//! scenario, judged by the deadline contract (no late decision, nothing lost while a daemon is
//! up, no panic, no unbounded memory growth, every decision record in the MCAP or counted as
//! dropped). The long run: `cargo build --release -p daemon -p tools --bins &&
//! target/release/weaver-stress --scenario all --seconds 120`.

use std::path::Path;
use std::process::Command;

use tests::{program, scratch_dir};

/// Slack on top of "end < 2 × start" for the daemon's resident memory [KiB]: lazily touched
/// iceoryx2 segments and allocator arenas, not growth with run time.
const RSS_SLACK_KIB: u64 = 64 * 1024;

/// The stress runs load the machine on purpose: one at a time, or they would starve each other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn run_stress(scenarios: &str, out: &Path) -> (Option<i32>, String, serde_json::Value) {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let output = Command::new(program("weaver-stress"))
        // Progress lines on stderr even though it is a pipe here (one per second at most).
        .env("WEAVER_PROGRESS", "1")
        .args([
            "--scenario",
            scenarios,
            "--seconds",
            "3",
            "--candidates",
            "2",
            // Debug builds on a loaded 2-core machine: wake the fallback well before the deadline.
            "--margin-ms",
            "40",
            "--out",
        ])
        .arg(out)
        .output()
        .expect("run weaver-stress");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("no summary.json ({e}): {text}"));
    let summary: serde_json::Value = serde_json::from_str(&summary).expect("summary is JSON");
    (output.status.code(), text, summary)
}

fn row<'a>(summary: &'a serde_json::Value, scenario: &str) -> &'a serde_json::Value {
    summary["rows"]
        .as_array()
        .expect("rows")
        .iter()
        .find(|r| r["scenario"] == scenario)
        .unwrap_or_else(|| panic!("no row for {scenario}: {summary:#}"))
}

fn u(v: &serde_json::Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The contract every scenario row must meet.
fn assert_row_holds(r: &serde_json::Value, table: &str) {
    let name = r["scenario"].as_str().unwrap_or("?");
    assert!(u(r, "batches") > 0, "{name}: no batch sent\n{table}");
    assert!(u(r, "decisions") > 0, "{name}: no decision at all\n{table}");
    assert_eq!(u(r, "late"), 0, "{name}: late decisions\n{table}");
    assert_eq!(
        u(r, "unexpected"),
        0,
        "{name}: duplicate or unexpected decisions\n{table}"
    );
    assert_eq!(
        u(r, "lost"),
        0,
        "{name}: batches lost while a daemon was up\n{table}"
    );
    assert_eq!(r["panicked"], false, "{name}: a process panicked\n{table}");
    assert_eq!(
        r["log_ok"], true,
        "{name}: decision log does not balance: {}\n{table}",
        r["log_error"]
    );
    let (start, end) = (u(r, "rss_start_kib"), u(r, "rss_end_kib"));
    assert!(start > 0 && end > 0, "{name}: RSS not measured\n{table}");
    assert!(
        end < 2 * start + RSS_SLACK_KIB,
        "{name}: daemon RSS grew from {start} to {end} KiB\n{table}"
    );
    assert_eq!(r["passed"], true, "{name}: {}\n{table}", r["problems"]);
}

/// Every scenario except `burst`, which has its own test below.
const SCENARIOS: [&str; 7] = [
    "nominal",
    "cpu-hogs",
    "tight-deadlines",
    "slow-log-disk",
    "client-restart",
    "daemon-restart",
    "malformed",
];

#[test]
fn a_short_stress_run_keeps_every_deadline_and_loses_nothing_from_the_log() {
    let out = scratch_dir("stress");
    let (code, text, summary) = run_stress(&SCENARIOS.join(","), &out);
    assert_eq!(code, Some(0), "weaver-stress failed:\n{text}");
    assert!(
        text.contains("| scenario |"),
        "no Markdown table printed:\n{text}"
    );
    for name in SCENARIOS {
        assert_row_holds(row(&summary, name), &text);
        assert!(
            text.lines().any(|l| l.starts_with(&format!("| {name} |"))),
            "no table row for {name}:\n{text}"
        );
    }
    // The throttled disk must actually have dropped (and counted) records, the planner still
    // publishing on time.
    let slow = row(&summary, "slow-log-disk");
    assert!(
        u(slow, "log_dropped") > 0,
        "slow-log-disk dropped nothing:\n{text}"
    );
    // Malformed batches of every kind of damage get the typed fallback, the others are served.
    let bad = row(&summary, "malformed");
    let invalid = bad["fallbacks"]["fallback_invalid_input"].as_u64();
    assert!(invalid >= Some(3), "{bad}");
    assert_eq!(invalid, Some(u(bad, "malformed")), "{bad}");
    for kind in ["nan_chunk", "candidate_count", "bad_magic"] {
        assert!(
            bad["malformed_kinds"][kind].as_u64() >= Some(1),
            "no {kind} batch: {bad}"
        );
    }
    assert!(
        u(bad, "decisions") > invalid.unwrap_or(0),
        "none served: {bad}"
    );
    // Deadlines below the compute: everything answered in time, by fallbacks.
    let tight = row(&summary, "tight-deadlines");
    assert_eq!(u(tight, "decisions"), u(tight, "batches"), "{tight}");
    let _ = std::fs::remove_dir_all(&out);
}

/// Ten batches per policy tick: every one gets a decision (the `Batches` stream buffers 16 per
/// subscriber; with 4 the daemon never saw 6 of every 10), none late although their fallbacks
/// share one deadline.
#[test]
fn a_burst_of_ten_batches_per_tick_gets_a_decision_for_every_batch() {
    let out = scratch_dir("stress_burst");
    let (code, text, summary) = run_stress("burst", &out);
    assert_row_holds(row(&summary, "burst"), &text);
    assert_eq!(code, Some(0), "weaver-stress failed:\n{text}");
    // While the scenario runs, its progress shows elapsed seconds and the daemon's counts.
    let ticks: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("weaver-stress burst: ") && l.contains(" decisions ("))
        .collect();
    assert!(
        !ticks.is_empty(),
        "no progress line inside the scenario:\n{text}"
    );
    assert!(
        ticks.iter().all(|l| l.contains("/3 s (")),
        "progress is not in seconds of the 3 s run: {ticks:?}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
