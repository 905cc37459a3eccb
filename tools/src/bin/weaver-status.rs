//! `weaver-status`: what the daemon serving a domain and its control-loop plugin report now, for
//! an operator or a health check. It only subscribes (to `status` and `robot_state`), so it never
//! takes a port a peer needs; each stream admits 4 subscribers while it runs.
//!
//! Exit status: 0 a daemon serves with its log writing (or logging off), 1 no daemon (no status
//! within `--timeout-s`, or the newest older than `--max-age-ms`), 3 degraded (the daemon not
//! serving, its log not writing, or with `--require-plugin` no live plugin), 2 a usage error.
//! `--watch` prints one line (or JSON object) per status until `--seconds` or Ctrl-C.

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use shm_types::services::{monotonic_ns, Stream, WeaverIpc};
use shm_types::{RobotState, Status};
use tools::status_view::{
    judge, render_line, render_report, to_json, Expectations, Received, Snapshot,
};

type Svc = ipc::Service;

#[derive(Debug, Parser)]
#[command(
    name = "weaver-status",
    version,
    about = "What weaverd and its control-loop plugin report on a domain (a health check: exit 0 serving, 1 no daemon, 3 degraded)"
)]
struct Cli {
    /// iceoryx2 domain of the daemon.
    #[arg(long, default_value = shm_types::services::DEFAULT_DOMAIN)]
    domain: String,
    /// iceoryx2 root directory, as the daemon's `[ipc] root` (default: iceoryx2's own).
    #[arg(long)]
    root: Option<std::path::PathBuf>,
    /// How long to wait for the first status [s] (the daemon publishes every `status_period_ms`,
    /// 1 s by default).
    #[arg(long, default_value_t = 5.0)]
    timeout_s: f64,
    /// A status older than this means no daemon [ms].
    #[arg(long, default_value_t = 3000)]
    max_age_ms: u64,
    /// Also require a control-loop plugin publishing robot states and not holding stale.
    #[arg(long)]
    require_plugin: bool,
    /// One JSON object (per status with --watch) in the decision log's encoding.
    #[arg(long)]
    json: bool,
    /// Print every status as it arrives instead of one report.
    #[arg(long)]
    watch: bool,
    /// With --watch: stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
}

/// How often the subscribers are polled [ms]: a status comes about once a second.
const POLL: Duration = Duration::from_millis(20);

/// After the first status, how long a robot state may still take to arrive (the plugin
/// publishes every 10 ms; its history sample comes with the publisher's next send).
const ROBOT_GRACE: Duration = Duration::from_millis(200);

struct Ports {
    status: Subscriber<Svc, Status, ()>,
    robot: Subscriber<Svc, RobotState, ()>,
    // Dropped last, with the ports: a node forgotten at exit stayed behind as a dead node.
    _node: iceoryx2::node::Node<Svc>,
}

/// The newest valid message waiting on `sub`, or `None`; an invalid one is said on stderr and
/// skipped (a peer that writes garbage must not make the report lie).
fn newest<T: Copy + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &Subscriber<Svc, T, ()>,
    stamp: fn(&T) -> u64,
    validate: fn(&T) -> Result<(), shm_types::ValidationError>,
    what: &str,
) -> Option<Received<T>> {
    let mut latest = None;
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                let message: T = *sample;
                drop(sample);
                match validate(&message) {
                    Ok(()) => latest = Some(message),
                    Err(e) => eprintln!("weaver-status: invalid {what} skipped: {e}"),
                }
            }
            Ok(None) => break,
            Err(e) => {
                eprintln!("weaver-status: receiving {what}: {e:?}");
                break;
            }
        }
    }
    latest.map(|message| Received {
        age_ns: monotonic_ns().saturating_sub(stamp(&message)),
        message,
    })
}

impl Ports {
    fn take(&self, snapshot: &mut Snapshot) -> bool {
        let status = newest(
            &self.status,
            |s| s.header.stamp_ns,
            Status::validate,
            "status",
        );
        let robot = newest(
            &self.robot,
            |r| r.header.stamp_ns,
            RobotState::validate,
            "robot state",
        );
        let fresh_status = status.is_some();
        if status.is_some() {
            snapshot.status = status;
        }
        if robot.is_some() {
            snapshot.robot = robot;
        }
        fresh_status
    }
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let timeout = match Duration::try_from_secs_f64(cli.timeout_s) {
        Ok(t) => t,
        Err(_) => return usage("--timeout-s must be a finite number of seconds ≥ 0"),
    };
    let watch_for = match cli.seconds.map(Duration::try_from_secs_f64) {
        None => None,
        Some(Ok(d)) => Some(d),
        Some(Err(_)) => return usage("--seconds must be a finite number of seconds ≥ 0"),
    };
    let expect = Expectations {
        max_status_age_ns: cli.max_age_ms.saturating_mul(1_000_000),
        require_plugin: cli.require_plugin,
    };
    let ports = match open(&cli) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("weaver-status: {e}");
            return ExitCode::from(1);
        }
    };
    let mut snapshot = Snapshot {
        status: None,
        robot: None,
    };
    if cli.watch {
        return watch(&cli, &ports, &expect, watch_for);
    }
    let start = Instant::now();
    let mut first_status = None;
    loop {
        if ports.take(&mut snapshot) && first_status.is_none() {
            first_status = Some(Instant::now());
        }
        let waited_for_robot =
            first_status.is_some_and(|t| snapshot.robot.is_some() || t.elapsed() >= ROBOT_GRACE);
        if waited_for_robot || start.elapsed() >= timeout {
            break;
        }
        std::thread::sleep(POLL);
    }
    let snapshot = snapshot.aged_to(monotonic_ns());
    let health = judge(&snapshot, &expect);
    if cli.json {
        println!("{}", to_json(&cli.domain, &snapshot, &health));
    } else {
        println!("{}", render_report(&cli.domain, &snapshot, &health));
    }
    ExitCode::from(health.exit_code() as u8)
}

fn watch(cli: &Cli, ports: &Ports, expect: &Expectations, seconds: Option<Duration>) -> ExitCode {
    let start = Instant::now();
    let mut snapshot = Snapshot {
        status: None,
        robot: None,
    };
    let mut previous: Option<Status> = None;
    let mut any = false;
    let stdout = std::io::stdout();
    while seconds.is_none_or(|s| start.elapsed() < s) {
        if ports.take(&mut snapshot) {
            any = true;
            let now = snapshot.aged_to(monotonic_ns());
            let mut out = stdout.lock();
            let written = if cli.json {
                writeln!(out, "{}", to_json(&cli.domain, &now, &judge(&now, expect)))
            } else {
                writeln!(out, "{}", render_line(previous.as_ref(), &now))
            };
            // A closed pipe (`| head`) ends the watch.
            if written.and_then(|()| out.flush()).is_err() {
                return ExitCode::SUCCESS;
            }
            previous = now.status.map(|s| s.message);
        }
        std::thread::sleep(POLL);
    }
    if any {
        ExitCode::SUCCESS
    } else {
        eprintln!(
            "weaver-status: no status from a daemon on domain {:?}",
            cli.domain
        );
        ExitCode::from(1)
    }
}

fn open(cli: &Cli) -> Result<Ports, String> {
    let mut ipc = WeaverIpc::new(&cli.domain).map_err(|e| e.to_string())?;
    if let Some(root) = &cli.root {
        ipc = ipc.with_root(root).map_err(|e| e.to_string())?;
    }
    let node = ipc
        .node::<Svc>("weaver-status")
        .map_err(|e| e.to_string())?;
    let status = ipc
        .subscriber::<Svc, Status>(&node, Stream::Status)
        .map_err(|e| e.to_string())?;
    let robot = ipc
        .subscriber::<Svc, RobotState>(&node, Stream::RobotState)
        .map_err(|e| e.to_string())?;
    Ok(Ports {
        status,
        robot,
        _node: node,
    })
}

fn usage(message: &str) -> ExitCode {
    eprintln!("weaver-status: {message}");
    ExitCode::from(2)
}
