//! What people look at after a run: `weaver-audit plot` PNG, the HTML report opened in a real
//! headless Chromium (screenshot has content, no console messages), and the Foxglove layout
//! checked against the channels, schemas and messages of a log written by the real logger.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{DecisionReason, RobotState, Status};
use weaver_log::{boxed_zeroed, DecisionRecord, LogContext, Logger, LoggerConfig};

const DECISIONS: u64 = 60;

fn temp_dir(name: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A session by the real logger: decisions 1..=60 every 100 ms with latency i ms against a 50 ms
/// budget (51.. miss), a deadline fallback every 10th and a no-context fallback first; status
/// reports and robot states as the daemon logs them. No trial ids.
fn session(dir: &Path) -> PathBuf {
    session_in_trials(dir, |_| 0)
}

/// [`session`] with decision `i` marked as belonging to trial `trial_of(i)`.
fn session_in_trials(dir: &Path, trial_of: fn(u64) -> u64) -> PathBuf {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(20);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut r = boxed_zeroed::<DecisionRecord>();
    for i in 1..=DECISIONS {
        r.clear();
        r.batch_seq = i;
        r.received_ns = 1_000_000_000 + i * 100_000_000;
        r.deadline_ns = r.received_ns + 50_000_000;
        r.compute_start_ns = r.received_ns + 100_000;
        r.compute_end_ns = r.received_ns + i * 1_000_000 - 50_000;
        r.published_ns = r.received_ns + i * 1_000_000;
        let (reason, chosen) = match i {
            1 => (DecisionReason::FallbackNoContext, 0),
            i if i % 10 == 0 => (DecisionReason::FallbackDeadline, 0),
            _ => (DecisionReason::Best, (i % 3) as u32),
        };
        r.reason = reason as u32;
        r.chosen_index = chosen;
        r.n_candidates = 3;
        r.evaluated_candidates = 3;
        r.advantages[..3].copy_from_slice(&[0.0, 0.1 * (i % 5) as f32, -0.2]);
        r.model_id = [0x5A; 32];
        r.trial_id = trial_of(i);
        while !p.decisions.push(&r) {
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut s = boxed_zeroed::<Status>();
        s.header = MessageHeader::new(MessageKind::Status, i, r.published_ns);
        s.state = shm_types::DaemonState::Ready as u32;
        s.decisions_published = i;
        while !p.statuses.push(&s) {
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut q = boxed_zeroed::<RobotState>();
        q.header = MessageHeader::new(MessageKind::RobotState, i, r.received_ns);
        q.q = [
            0.1 * i as f64 / DECISIONS as f64,
            -0.3,
            0.0,
            -2.0,
            0.0,
            1.8,
            0.8,
        ];
        q.commanded_q = q.q;
        while !p.robot_states.push(&q) {
            std::thread::sleep(Duration::from_millis(1));
        }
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

/// RGB pixels of a PNG file.
fn decode_png(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let px = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    (info.width, info.height, px)
}

#[test]
fn plot_writes_a_png_with_the_series_and_text() {
    let dir = temp_dir("audit-png");
    let file = session(&dir);
    let png_path = dir.join("p.png");
    let out = audit(&[
        "plot",
        s(&file),
        "-o",
        s(&png_path),
        "--width",
        "900",
        "--height",
        "700",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (w, h, px) = decode_png(&png_path);
    assert_eq!((w, h), (900, 700));
    let count = |f: &dyn Fn(&[u8; 3]) -> bool| px.iter().filter(|p| f(p)).count();
    // plotters' pure RED (deadline budget, missed markers), BLUE (latency, advantages),
    // GREEN (chosen advantages) and BLACK (axes, text).
    assert!(count(&|p| *p == [255, 0, 0]) > 200, "deadline line drawn");
    assert!(count(&|p| *p == [0, 0, 255]) > 200, "latency line drawn");
    assert!(count(&|p| *p == [0, 255, 0]) > 100, "chosen markers drawn");
    assert!(count(&|p| *p == [0, 0, 0]) > 2_000, "axes and text drawn");
    // The same plot as SVG still works, and an unknown extension is refused by name.
    assert!(audit(&["plot", s(&file), "-o", s(&dir.join("p.svg"))])
        .status
        .success());
    let bad = audit(&["plot", s(&file), "-o", s(&dir.join("p.gif"))]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("gif"));
}

/// `chromium` (Debian) or `$WEAVER_CHROMIUM`; tools/test.sh installs it.
fn chromium() -> PathBuf {
    if let Some(p) = std::env::var_os("WEAVER_CHROMIUM") {
        return p.into();
    }
    for name in ["chromium", "chromium-browser"] {
        for dir in std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()) {
            if dir.join(name).is_file() {
                return dir.join(name);
            }
        }
    }
    panic!("no chromium found: tools/test.sh installs it (apt-get install chromium), or set WEAVER_CHROMIUM");
}

/// Loads `page` in a fresh headless Chromium; returns (screenshot path, console lines).
fn open_in_browser(page: &Path, dir: &Path) -> (PathBuf, Vec<String>) {
    let shot = dir.join(format!(
        "{}.png",
        page.file_stem().unwrap().to_string_lossy()
    ));
    let profile = dir.join(format!(
        "profile-{}",
        page.file_stem().unwrap().to_string_lossy()
    ));
    let out = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
            "--hide-scrollbars",
            "--window-size=1280,3000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium failed: {stderr}");
    // Chromium logs every console message (any level) and uncaught exception as INFO:CONSOLE.
    let console = stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(String::from)
        .collect();
    (shot, console)
}

/// Two trials of 30 decisions: the report's trial table gives each its own counts, as designed
/// in [`session`] (trial 1: the no-context fallback and deadline fallbacks at 10, 20, 30;
/// trial 2: fallbacks at 40, 50, 60 and the ten misses 51..=60).
#[test]
fn report_gives_every_trial_its_own_outcome() {
    let dir = temp_dir("audit-report-trials");
    let log_dir = dir.join("mcap");
    std::fs::create_dir_all(&log_dir).unwrap();
    session_in_trials(&log_dir, |i| if i <= 30 { 1 } else { 2 });
    let html_path = dir.join("report.html");
    let out = audit(&["report", s(&log_dir), "-o", s(&html_path)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(&html_path).unwrap();
    assert!(!html.contains("id=\"no-trials\""), "this log has trial ids");
    let table = &html[html.find("<table id=\"trials\">").expect("a trials table")..];
    let table = &table[..table.find("</table>").unwrap()];
    // trial, decisions, model choices, fallbacks, deadline misses
    assert!(
        table.contains("<tr><td>1</td><td>30</td><td>26</td><td>4</td><td>0</td>"),
        "{table}"
    );
    assert!(
        table.contains("<tr><td>2</td><td>30</td><td>27</td><td>3</td><td>10</td>"),
        "{table}"
    );
    assert_eq!(table.matches("<tr><td>").count(), 2, "{table}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_opens_in_a_headless_browser_with_content_and_no_console_errors() {
    let dir = temp_dir("audit-report");
    let log_dir = dir.join("mcap");
    std::fs::create_dir_all(&log_dir).unwrap();
    session(&log_dir);
    let html_path = dir.join("report.html");
    let out = audit(&["report", s(&log_dir), "-o", s(&html_path)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(&html_path).unwrap();
    assert!(
        !html.contains("src=") && !html.contains("href="),
        "self-contained: no links"
    );
    // The designed numbers: 60 published, 10 misses (51..=60), 6 deadline fallbacks, 1 no-context.
    assert!(
        html.contains("<td>published</td><td>60</td>"),
        "summary table"
    );
    assert!(html.contains("<td>deadline misses</td><td>10</td>"));
    assert!(html.contains("<td>fallback_deadline</td><td>6</td>"));
    assert!(html.contains("<td>fallback_no_context</td><td>1</td>"));
    assert!(html.contains("fallbacks over time (7, cumulative per reason)"));
    assert!(
        html.contains("id=\"no-trials\""),
        "this log has no trial ids"
    );

    // The browser's console check can fail: a page with an error is caught.
    let broken = dir.join("broken.html");
    std::fs::write(
        &broken,
        "<!DOCTYPE html><p>x</p><script>console.error('weaver-canary')</script>",
    )
    .unwrap();
    let (_, console) = open_in_browser(&broken, &dir);
    assert!(
        console.iter().any(|l| l.contains("weaver-canary")),
        "{console:?}"
    );

    let (shot, console) = open_in_browser(&html_path, &dir);
    assert!(console.is_empty(), "console messages: {console:?}");
    let (w, h, px) = decode_png(&shot);
    assert_eq!((w, h), (1280, 3000));
    let inked = px.iter().filter(|p| p.iter().all(|&c| c < 160)).count();
    let colored = px
        .iter()
        .filter(|p| **p == [255, 0, 0] || **p == [0, 0, 255])
        .count();
    assert!(
        inked > 5_000,
        "text and tables rendered: {inked} dark pixels"
    );
    assert!(colored > 500, "charts rendered: {colored} red/blue pixels");
}

#[test]
fn foxglove_layout_fits_the_channels_the_log_really_has() {
    let dir = temp_dir("audit-foxglove");
    let file = session(&dir);
    let layout = Path::new(env!("CARGO_MANIFEST_DIR")).join("foxglove/weaver-decisions.json");
    let out = audit(&["foxglove-check", s(&layout), s(&file)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("panel paths fit"), "{stdout}");

    // A layout naming a field, a topic and an index the log does not have fails, naming each.
    let text = std::fs::read_to_string(&layout)
        .unwrap()
        .replace("/planner/decision.slack_ms", "/planner/decision.slack_us")
        .replace("\"/log/stats\"", "\"/log/nothing\"")
        .replace("/robot/state.q[3]", "/robot/state.gripper[3]");
    let bad = dir.join("bad-layout.json");
    std::fs::write(&bad, text).unwrap();
    let out = audit(&["foxglove-check", s(&bad), s(&file)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    for needle in ["slack_us", "/log/nothing", "gripper"] {
        assert!(stdout.contains(needle), "{needle} named: {stdout}");
    }
}
