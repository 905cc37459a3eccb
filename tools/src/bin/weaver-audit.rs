//! weaver-audit: offline audit of the planner daemon's MCAP decision logs.
//!
//! Exit codes: 0 success (replay: every decision agreed), 1 replay mismatch, an unreplayable or
//! unrecorded decision, or nothing replayed from logs that hold decisions, 2 unreadable input,
//! bad usage or replay unavailable.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tools::audit::{self, export::Format, AuditError};
use weaver_log::read::ReadOptions;

#[derive(Parser)]
#[command(
    name = "weaver-audit",
    about = "Audit, plot, replay and recover weaver decision logs (MCAP)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Decision statistics: reasons, on-time rate, latency percentiles, chosen index, margins.
    Summary {
        /// Log files or directories of them (any sessions; the logger's loss counts are summed over them).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Read unfinished files up to their torn tail instead of refusing them.
        #[arg(long)]
        lenient: bool,
    },
    /// One row per decision record.
    Decisions {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long, value_enum, default_value = "csv")]
        format: Format,
        /// Output file (default stdout).
        #[arg(short, long)]
        output: Option<PathBuf>,
        #[arg(long)]
        lenient: bool,
    },
    /// Plot (SVG or PNG by the file name): latency over time against the deadline, advantages
    /// per decision.
    Plot {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Output file: `.svg` or `.png`.
        #[arg(short, long)]
        output: PathBuf,
        #[arg(long, default_value_t = 1200)]
        width: u32,
        #[arg(long, default_value_t = 900)]
        height: u32,
        #[arg(long)]
        lenient: bool,
    },
    /// One self-contained HTML page per daemon run: summary tables, latency/advantage/fallback
    /// charts, per-trial outcomes. Several runs in the input give `<stem>-<session>.html` each.
    Report {
        /// Log directories or files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Output HTML file.
        #[arg(short, long, default_value = "report.html")]
        output: PathBuf,
        #[arg(long)]
        lenient: bool,
    },
    /// Check a Foxglove layout against the channels, schemas and messages of log files; exit 1
    /// naming every panel path the log cannot fill.
    FoxgloveCheck {
        /// Layout JSON (e.g. tools/foxglove/weaver-decisions.json).
        layout: PathBuf,
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Re-run the model on each decision's logged inputs and seed; exit 1 on any mismatch, on
    /// a decision that cannot be replayed (its inputs or its record missing, or counted lost by
    /// the logger), or when the logs hold decisions and none was replayed.
    Replay {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Model weights (safetensors) the decisions were made with.
        #[arg(long)]
        model: PathBuf,
        /// Action adapter weights the daemon ran with (`[adapter] weights`): each decision's
        /// fed world-model actions are derived from its logged chunks and compared. Default: the
        /// file the log names, if it is on this machine; without one they are taken as logged
        /// (and the report says so).
        #[arg(long)]
        adapter: Option<PathBuf>,
    },
    /// Rewrite the readable part of an unfinished (crashed) file as a finished, indexed file.
    Recover {
        input: PathBuf,
        /// Output (default: `<input stem>.recovered.mcap`).
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

fn options(lenient: bool, frames: bool) -> ReadOptions {
    ReadOptions {
        strict: !lenient,
        frames,
        tasks: frames,
    }
}

fn run(cli: Cli) -> Result<ExitCode, AuditError> {
    match cli.command {
        Command::Summary {
            files,
            json,
            lenient,
        } => {
            let logs = audit::load_digests(&files, options(lenient, false))?;
            let summary = audit::summary::summarize(&logs);
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&summary).unwrap_or_default()
                );
            } else {
                print!("{}", audit::summary::render(&summary));
            }
        }
        Command::Decisions {
            files,
            format,
            output,
            lenient,
        } => {
            let options = options(lenient, false);
            let io = |path: PathBuf| move |source| AuditError::Io { path, source };
            match output {
                Some(path) => {
                    audit::check_output_is_no_input(&path, &files)?;
                    let file = std::fs::File::create(&path).map_err(io(path.clone()))?;
                    let mut w = std::io::BufWriter::new(file);
                    audit::export::write_decisions(&files, options, format, &mut w, &path)?;
                    w.flush().map_err(io(path))?;
                }
                None => {
                    let stdout = std::io::stdout();
                    let mut w = std::io::BufWriter::new(stdout.lock());
                    let name = PathBuf::from("<stdout>");
                    audit::export::write_decisions(&files, options, format, &mut w, &name)?;
                    w.flush().map_err(io(name))?;
                }
            }
        }
        Command::Plot {
            files,
            output,
            width,
            height,
            lenient,
        } => {
            let format = audit::plot::ImageFormat::from_path(&output)?;
            audit::check_output_is_no_input(&output, &files)?;
            let logs = audit::load_digests(&files, options(lenient, false))?;
            for log in &logs {
                if let Some(path) = &log.file.path {
                    audit::warn_if_torn(path, log.file.tail_error.as_deref());
                }
            }
            let image = audit::plot::render(&logs, (width, height), format)?;
            std::fs::write(&output, image).map_err(|source| AuditError::Io {
                path: output.clone(),
                source,
            })?;
            eprintln!("wrote {}", output.display());
        }
        Command::Report {
            files,
            output,
            lenient,
        } => {
            let logs = audit::load_digests(&files, options(lenient, false))?;
            let runs = audit::report::sessions(logs);
            for (session, logs) in &runs {
                let html = audit::report::render_html(session, logs)?;
                let path = audit::report::output_for(&output, session, runs.len());
                audit::check_output_is_no_input(&path, &files)?;
                std::fs::write(&path, html).map_err(|source| AuditError::Io {
                    path: path.clone(),
                    source,
                })?;
                println!("{}", path.display());
            }
        }
        Command::FoxgloveCheck { layout, files } => {
            let text = std::fs::read_to_string(&layout).map_err(|source| AuditError::Io {
                path: layout.clone(),
                source,
            })?;
            let value: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| AuditError::Layout(format!("{}: {e}", layout.display())))?;
            let refs = audit::foxglove::references(&value)
                .map_err(|e| AuditError::Layout(format!("{}: {e}", layout.display())))?;
            let mut failed = false;
            for file in audit::expand(&files)? {
                let problems = audit::foxglove::check(&refs, &audit::foxglove::channels(&file)?);
                for p in &problems {
                    println!("{}: {p}", file.display());
                }
                failed |= !problems.is_empty();
                if problems.is_empty() {
                    println!("{}: all {} panel paths fit", file.display(), refs.len());
                }
            }
            if failed {
                return Ok(ExitCode::from(1));
            }
        }
        Command::Replay {
            files,
            model,
            adapter,
        } => {
            let replayed = audit::replay::replay_files(&files, options(false, true), |file| {
                audit::replay::planner_replayer(
                    &model,
                    adapter.as_deref(),
                    std::slice::from_ref(file),
                )
            })?;
            eprintln!(
                "{} decisions have all their inputs in their file, {} do not",
                replayed.ready,
                replayed.missing.len()
            );
            if let Some(e) = replayed.unavailable {
                return Err(e);
            }
            let report = replayed.report;
            print!("{}", audit::replay::render(&report));
            if !report.all_agree() {
                return Ok(ExitCode::from(1));
            }
        }
        Command::Recover { input, output } => {
            let output = output.unwrap_or_else(|| audit::recovered_name(&input));
            let report = weaver_log::recover::recover_file(&input, &output)?;
            println!(
                "recovered {} messages, {} metadata, {} attachments into {}",
                report.messages,
                report.metadata,
                report.attachments,
                output.display()
            );
            if let Some(why) = &report.stopped_by {
                println!(
                    "input ended early at byte {} of {}: {why}",
                    report.read_bytes, report.input_bytes
                );
            }
            if let Some(why) = &report.skipped_by {
                println!(
                    "skipped {} damaged records (first: {why})",
                    report.skipped_records
                );
            }
            if report.lost_data() {
                println!("the input holds data that could not be recovered: keep it");
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("weaver-audit: {err}");
            ExitCode::from(2)
        }
    }
}
