//! weaver-audit on logs written by the real logger: statistics against a session designed with
//! known answers, exports, plot, recovery, replay plumbing, and damaged input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{DecisionReason, LatentFrame, TaskEmbedding};
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::replay::{replay_logs, DecisionReplayer, ReplayInputs, ReplayOutcome};
use weaver_log::{boxed_zeroed, DecisionRecord, LogContext, Logger, LoggerConfig};

const DECISIONS: u64 = 100;
const LATE: u64 = 3;
const MODEL: [u8; 32] = [0xAB; 32];

fn temp_dir(name: &str) -> PathBuf {
    // Unique per call: tests of one binary run in parallel and may share a name.
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Decision `i` (1-based): publish latency i ms against a 95 ms budget (so 96..=100 miss),
/// chosen 2 for i ≤ 50, 1 for 51..=90, a low-advantage fallback (0) above; advantages
/// [0, 0.25, 0.5, 0.75] (margin 0.25). Memory/history frames are frames i .. i+7.
fn decision(r: &mut DecisionRecord, i: u64, late: bool) {
    r.clear();
    r.batch_seq = i;
    r.frame_seq = i + 7;
    r.received_ns = 1_000_000_000 + i * 100_000_000;
    r.deadline_ns = r.received_ns + 95_000_000;
    r.compute_start_ns = r.received_ns + 500_000;
    r.compute_end_ns = r.received_ns + i * 1_000_000 - 100_000;
    r.published_ns = if late {
        0
    } else {
        r.received_ns + i * 1_000_000
    };
    r.late = late as u32;
    let (reason, chosen) = match i {
        1..=50 => (DecisionReason::Best, 2),
        51..=90 => (DecisionReason::Best, 1),
        _ => (DecisionReason::FallbackLowAdvantage, 0),
    };
    r.reason = reason as u32;
    r.chosen_index = chosen;
    r.model_reason = r.reason;
    r.model_chosen_index = chosen;
    r.n_candidates = 4;
    r.evaluated_candidates = 4;
    r.advantages[..4].copy_from_slice(&[0.0, 0.25, 0.5, 0.75]);
    r.n_memory = 6;
    r.n_history = 2;
    r.horizon_frames = 3;
    r.n_frames = 5;
    r.memory_frame_seqs[..6].copy_from_slice(&[i, i + 1, i + 2, i + 3, i + 4, i + 5]);
    r.history_frame_seqs[..2].copy_from_slice(&[i + 6, i + 7]);
    r.task_seq = 1;
    r.model_id = MODEL;
    r.noise_seed = i * 31;
    r.motion.kind = weaver_log::record::motion_kind::CHUNK;
    r.motion.targets_used = 15 - (i % 3) as u32;
    r.motion.targets_dropped = (i % 3) as u32;
    r.motion.braked = i.is_multiple_of(5) as u32;
    r.motion.activation_pushed_ns = i * 250_000;
}

fn frame(seq: u64) -> Box<LatentFrame> {
    let mut f = boxed_zeroed::<LatentFrame>();
    // Captured before the decisions that use it (decision i computes at 1 s + i · 100 ms and
    // uses frames i ..= i + 7): replay takes no frame stamped after a decision's compute start.
    f.header = MessageHeader::new(MessageKind::LatentFrame, seq, seq * 100_000_000);
    f.n_views = 1;
    f.tokens_per_view = 2;
    f.features_per_token = 2;
    f
}

/// Writes the designed session; returns the finished file.
fn session(dir: &Path, log_frames: bool) -> PathBuf {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(20);
    config.log_frames = log_frames;
    // Room for every decision: a refused push counts as dropped (a decision lost to the log,
    // which replay reports) even though this test pushes it again.
    config.queues.decisions = (DECISIONS + LATE) as usize;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut task = boxed_zeroed::<TaskEmbedding>();
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, 1);
    task.embedding_len = 4;
    assert!(p.tasks.push(&task));
    let mut r = boxed_zeroed::<DecisionRecord>();
    let push_wait = |p: &mut weaver_log::LogProducers, r: &DecisionRecord| {
        while !p.decisions.push(r) {
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    for seq in 1..=DECISIONS + 7 {
        while !p.frames.push(&frame(seq)) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    for i in 1..=DECISIONS {
        decision(&mut r, i, false);
        push_wait(&mut p, &r);
    }
    for i in 1..=LATE {
        decision(&mut r, i, true);
        push_wait(&mut p, &r);
    }
    let report = logger.shutdown().unwrap();
    report.files[0].clone()
}

fn audit(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weaver-audit"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn summary_reports_the_designed_statistics() {
    let dir = temp_dir("audit-summary");
    let file = session(&dir, false);
    let out = audit(&["summary", "--json", s(&file)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["decisions"], DECISIONS + LATE);
    assert_eq!(v["published"], DECISIONS);
    assert_eq!(v["late_results"], LATE);
    assert_eq!(v["reasons"]["best"], 90);
    assert_eq!(v["reasons"]["fallback_low_advantage"], 10);
    assert_eq!(v["deadline_misses"], 5);
    assert!((v["on_time_rate"].as_f64().unwrap() - 0.95).abs() < 1e-12);
    let lat = &v["publish_latency_ms"];
    for (key, expected) in [("p50", 50.0), ("p99", 99.0), ("max", 100.0)] {
        assert!(
            (lat[key].as_f64().unwrap() - expected).abs() < 1e-9,
            "{key}: {lat}"
        );
    }
    assert_eq!(v["chosen_index_histogram"]["0"], 10);
    assert_eq!(v["chosen_index_histogram"]["1"], 40);
    assert_eq!(v["chosen_index_histogram"]["2"], 50);
    assert!((v["advantage_margin"]["p50"].as_f64().unwrap() - 0.25).abs() < 1e-7);

    let text = audit(&["summary", s(&dir)]);
    assert!(text.status.success());
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(
        text.contains("95.00 %") && text.contains("5 deadline misses"),
        "{text}"
    );
    assert!(
        text.contains("log records dropped (queue full): "),
        "{text}"
    );
}

#[test]
fn decisions_export_has_one_row_per_record() {
    let dir = temp_dir("audit-export");
    let file = session(&dir, false);
    let csv = audit(&["decisions", s(&file)]);
    assert!(csv.status.success());
    let csv = String::from_utf8(csv.stdout).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len() as u64, 1 + DECISIONS + LATE);
    let columns = lines[0].split(',').count();
    assert!(
        lines.iter().all(|l| l.split(',').count() == columns),
        "every row has every column"
    );
    assert!(lines[1].contains(",best,2,0,"), "{}", lines[1]);
    // Decision 5's motion: 13 targets used, 2 dropped, braked, activation pushed 1.25 ms.
    let header: Vec<&str> = lines[0].split(',').collect();
    let row5: Vec<&str> = lines[5].split(',').collect();
    let col = |name: &str| row5[header.iter().position(|h| *h == name).unwrap()];
    assert_eq!(
        [
            col("batch_seq"),
            col("motion"),
            col("targets_used"),
            col("targets_dropped"),
            col("braked")
        ],
        ["5", "chunk", "13", "2", "1"]
    );
    assert_eq!(col("activation_pushed_ms").parse::<f64>().unwrap(), 1.25);

    let out = dir.join("d.jsonl");
    assert!(
        audit(&["decisions", "--format", "jsonl", "-o", s(&out), s(&file)])
            .status
            .success()
    );
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len() as u64, DECISIONS + LATE);
    assert_eq!(rows[95]["batch_seq"], 96);
    assert_eq!(rows[95]["reason"], "fallback_low_advantage");
    assert!(
        rows[95]["slack_ms"].as_f64().unwrap() < 0.0,
        "decision 96 missed its deadline"
    );
    assert_eq!(rows[DECISIONS as usize]["late"], true);
    assert_eq!(rows[4]["motion"], "chunk");
    assert_eq!(rows[4]["targets_dropped"], 2);
    assert_eq!(rows[4]["braked"], true);
}

#[test]
fn plot_draws_every_advantage_and_marks_misses() {
    let dir = temp_dir("audit-plot");
    let file = session(&dir, false);
    let svg = dir.join("p.svg");
    let out = audit(&["plot", s(&file), "-o", s(&svg)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg"));
    assert_eq!(
        text.matches("<circle").count() as u64,
        4 * DECISIONS,
        "one marker per candidate advantage"
    );
    assert!(text.contains("publish latency"));
    // PNG is written too (pixels checked in audit_report.rs); other image types are refused.
    assert!(audit(&["plot", s(&file), "-o", s(&dir.join("p.png"))])
        .status
        .success());
    assert!(!audit(&["plot", s(&file), "-o", s(&dir.join("p.jpg"))])
        .status
        .success());
}

#[test]
fn recover_cli_repairs_a_truncated_file() {
    let dir = temp_dir("audit-recover");
    let file = session(&dir, true);
    let bytes = std::fs::read(&file).unwrap();
    let torn = dir.join("torn.mcap.partial");
    // Cut the summary and part of the data: what a killed writer leaves.
    std::fs::write(&torn, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let summary = audit(&["summary", s(&torn)]);
    assert_eq!(summary.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&summary.stderr).contains("recover"),
        "the error says what to do"
    );
    let out = audit(&["recover", s(&torn)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recovered = dir.join("torn.recovered.mcap");
    let log = read_log(&recovered, ReadOptions::strict()).unwrap();
    let full = read_log(&file, ReadOptions::strict()).unwrap();
    let kept: u64 = log.topic_counts.values().sum();
    assert!(
        kept > 0 && kept < full.topic_counts.values().sum::<u64>(),
        "a strict prefix survives"
    );
    let said = format!("recovered {kept} messages");
    assert!(String::from_utf8_lossy(&out.stdout).contains(&said));
    let summary = audit(&["summary", s(&recovered)]);
    assert!(summary.status.success());
}

#[test]
fn damaged_input_gives_exit_2_and_a_message() {
    let dir = temp_dir("audit-damaged");
    let file = session(&dir, false);
    let mut bytes = std::fs::read(&file).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid..mid + 16].iter_mut().for_each(|b| *b ^= 0xFF);
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    for cmd in ["summary", "decisions"] {
        let out = audit(&[cmd, s(&bad)]);
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.starts_with("weaver-audit: ") && !err.contains("panicked"),
            "{err}"
        );
    }
    let out = audit(&["summary", s(&dir.join("missing.mcap"))]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn replay_without_model_setup_refuses_instead_of_passing() {
    let dir = temp_dir("audit-replay-cli");
    let file = session(&dir, true);
    let out = audit(&[
        "replay",
        s(&file),
        "--model",
        "/nonexistent/model.safetensors",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("replay unavailable"), "{err}");
    assert!(
        err.contains(&format!(
            "{} decisions have all their inputs",
            DECISIONS + LATE
        )),
        "{err}"
    );
}

/// Test double of the planner: hands back the logged scores (after checking it was given the
/// record's inputs), optionally corrupted, to exercise the comparison — not a model.
struct Scripted {
    flip_advantage_of: Option<u64>,
    wrong_choice_of: Option<u64>,
}

impl DecisionReplayer for Scripted {
    fn model_id(&self) -> [u8; 32] {
        MODEL
    }
    fn replay(&mut self, inputs: &ReplayInputs<'_>) -> Result<ReplayOutcome, String> {
        let r = inputs.record;
        let seqs: Vec<u64> = inputs.memory_frames.iter().map(|f| f.header.seq).collect();
        assert_eq!(seqs, r.memory_frame_seqs());
        let seqs: Vec<u64> = inputs.history_frames.iter().map(|f| f.header.seq).collect();
        assert_eq!(seqs, r.history_frame_seqs());
        assert_eq!(inputs.task.header.seq, r.task_seq);
        let mut outcome = ReplayOutcome {
            reason: r.model_reason,
            chosen_index: r.model_chosen_index,
            evaluated_candidates: r.evaluated_candidates,
            advantages: r.advantages,
        };
        if self.flip_advantage_of == Some(r.batch_seq) {
            outcome.advantages[3] = f32::from_bits(outcome.advantages[3].to_bits() ^ 1);
        }
        if self.wrong_choice_of == Some(r.batch_seq) {
            outcome.chosen_index = 3;
        }
        Ok(outcome)
    }
}

#[test]
fn replay_comparison_is_bit_exact_and_finds_missing_inputs() {
    let dir = temp_dir("audit-replay");
    let file = session(&dir, true);
    let logs = vec![read_log(
        &file,
        ReadOptions {
            strict: true,
            frames: true,
            tasks: true,
        },
    )
    .unwrap()];
    let report = replay_logs(
        &logs,
        &mut Scripted {
            flip_advantage_of: None,
            wrong_choice_of: None,
        },
    );
    assert_eq!(report.checked, DECISIONS + LATE);
    assert!(report.all_agree(), "{report:?}");

    let report = replay_logs(
        &logs,
        &mut Scripted {
            flip_advantage_of: Some(7),
            wrong_choice_of: Some(9),
        },
    );
    let fields: Vec<(u64, &str)> = report
        .mismatches
        .iter()
        .map(|m| (m.batch_seq, m.field.as_str()))
        .collect();
    assert_eq!(
        fields,
        vec![(7, "advantages[3]"), (9, "model_chosen_index")]
    );
    assert!(!report.all_agree());

    // Without the bulk channel nothing can be replayed, and the report says why.
    let dir = temp_dir("audit-replay-noframes");
    let file = session(&dir, false);
    let logs = vec![read_log(
        &file,
        ReadOptions {
            strict: true,
            frames: true,
            tasks: true,
        },
    )
    .unwrap()];
    let report = replay_logs(
        &logs,
        &mut Scripted {
            flip_advantage_of: None,
            wrong_choice_of: None,
        },
    );
    assert_eq!(report.checked, 0);
    assert_eq!(report.not_replayable.len() as u64, DECISIONS + LATE);
    assert!(report.not_replayable[0].1.contains("/camera/latents"));
    assert!(!report.all_agree());
}

/// Two daemon runs that start in the same UTC second write separate files with separate session
/// ids, so `report` gives each run its own page and replay never mixes their inputs.
#[test]
fn two_runs_started_in_one_second_stay_two_runs() {
    let dir = temp_dir("audit-two-runs");
    // Start at the beginning of a second, so both runs likely fall in it.
    let now = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
    };
    let second = now().as_secs();
    while now().as_secs() == second {
        std::thread::sleep(Duration::from_millis(1));
    }
    let a = session(&dir, true);
    let b = session(&dir, true);
    assert_ne!(a, b, "the second run overwrote the first run's file");
    let out = dir.join("report.html");
    let o = audit(&["report", s(&dir), "-o", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pages: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "html"))
        .collect();
    assert_eq!(pages.len(), 2, "one page per run: {pages:?}");

    // Replay keys inputs by session: each run's decisions find their own run's frames.
    let options = ReadOptions {
        strict: true,
        frames: true,
        tasks: true,
    };
    let logs = vec![
        read_log(&a, options).unwrap(),
        read_log(&b, options).unwrap(),
    ];
    assert_ne!(logs[0].session(), logs[1].session());
    let report = replay_logs(
        &logs,
        &mut Scripted {
            flip_advantage_of: None,
            wrong_choice_of: None,
        },
    );
    assert_eq!(report.checked, 2 * (DECISIONS + LATE), "{report:?}");
    assert!(report.all_agree());
}

// A folder with a file the logger abandoned (disk full) and not yet recovered: the summary says it
// left it out instead of silently auditing less than the folder holds.
#[test]
fn unfinished_files_in_a_folder_are_named_not_skipped_silently() {
    let dir = temp_dir("audit-unfinished");
    let file = session(&dir, false);
    let partial = dir.join("weaver-abandoned-0000.mcap.partial");
    std::fs::copy(&file, &partial).unwrap();
    let damaged = dir.join("weaver-crashed-0000.mcap.damaged");
    std::fs::copy(&file, &damaged).unwrap();
    let out = audit(&["summary", dir.to_str().unwrap()]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("2 unfinished log files left out")
            && stderr.contains("weaver-abandoned-0000.mcap.partial")
            && stderr.contains("weaver-crashed-0000.mcap.damaged"),
        "{stderr}"
    );
}

/// `decisions -o` naming the log it reads (given, or in a folder given) emptied that log before
/// reading it: exit 2, and the log was gone. Refused, the log stays intact.
#[test]
fn an_output_naming_an_input_log_is_refused_and_the_log_kept() {
    let dir = temp_dir("audit-output-is-input");
    let file = session(&dir, false);
    let before = std::fs::read(&file).unwrap();
    for args in [
        vec!["decisions", s(&file), "-o", s(&file)],
        vec!["decisions", s(&dir), "-o", s(&file)],
    ] {
        let out = audit(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("the output is one of the input logs"), "{err}");
        assert_eq!(
            std::fs::read(&file).unwrap(),
            before,
            "{args:?}: the log is intact"
        );
    }
    read_log(&file, ReadOptions::strict()).unwrap();
}

/// A log cut short, exported or plotted with `--lenient`, gave the rows before the tear with
/// nothing saying the file ended early (`summary` and `report` say it).
#[test]
fn a_torn_log_read_leniently_is_named_as_ended_early() {
    let dir = temp_dir("audit-lenient-torn");
    let file = session(&dir, false);
    let bytes = std::fs::read(&file).unwrap();
    let torn = dir.join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() / 2]).unwrap();
    let csv = dir.join("rows.csv");
    let png = dir.join("plot.svg");
    for args in [
        vec!["decisions", "--lenient", s(&torn), "-o", s(&csv)],
        vec!["plot", "--lenient", s(&torn), "-o", s(&png)],
    ] {
        let out = audit(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {err}");
        assert!(
            err.contains(&format!("{}: ended early", torn.display())),
            "{args:?}: {err}"
        );
    }
}
