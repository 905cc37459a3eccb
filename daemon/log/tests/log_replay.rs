//! Replay's input lookup on logs written by the real logger: each decision is matched with the
//! frames and task it used, although seqs repeat (a restarted publisher counts from 1 again)
//! and although a rotated file holds only part of the session.

mod log_common;

use std::time::Duration;

use log_common::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::{MAX_CANDIDATES, MODEL_ID_BYTES};
use shm_types::{LatentFrame, TaskEmbedding};
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::replay::{replay_logs, DecisionReplayer, ReplayInputs, ReplayOutcome};
use weaver_log::{boxed_zeroed, DecisionRecord, LogContext, Logger, LoggerConfig, RecordSink};

const MODEL: [u8; MODEL_ID_BYTES] = [0x5a; MODEL_ID_BYTES];

/// A stand-in model whose scores depend on every input's content: a decision replayed against a
/// frame or task other than the one it used gets other advantages, i.e. a mismatch.
struct ContentModel;

/// Candidate `c`'s advantage over `frames` (oldest first) and `task`.
fn score(frames: &[&LatentFrame], task: &TaskEmbedding, c: usize) -> f32 {
    let frames: f32 = frames
        .iter()
        .enumerate()
        .map(|(k, f)| f.latents[0] * (k + 1) as f32 + f.state[0])
        .sum();
    frames + task.embedding[0] * 0.5 + c as f32 * 0.125
}

impl DecisionReplayer for ContentModel {
    fn model_id(&self) -> [u8; MODEL_ID_BYTES] {
        MODEL
    }

    fn replay(&mut self, inputs: &ReplayInputs<'_>) -> Result<ReplayOutcome, String> {
        let frames: Vec<&LatentFrame> = inputs
            .memory_frames
            .iter()
            .chain(&inputs.history_frames)
            .copied()
            .collect();
        let r = inputs.record;
        let mut advantages = [0.0; MAX_CANDIDATES];
        for (c, a) in advantages
            .iter_mut()
            .enumerate()
            .take(r.evaluated_candidates as usize)
        {
            *a = score(&frames, inputs.task, c);
        }
        // Selection is not what this model stands in for: it echoes the logged choice.
        Ok(ReplayOutcome {
            reason: r.model_reason,
            chosen_index: r.model_chosen_index,
            evaluated_candidates: r.evaluated_candidates,
            advantages,
        })
    }
}

/// Frame `seq` of publisher run `run`, captured at `stamp_ns`: content differs between runs.
fn run_frame(run: u64, seq: u64, stamp_ns: u64) -> Box<LatentFrame> {
    let mut f = boxed_zeroed::<LatentFrame>();
    f.header = MessageHeader::new(MessageKind::LatentFrame, seq, stamp_ns);
    f.n_views = 1;
    f.tokens_per_view = 60;
    f.features_per_token = 64;
    f.latents[0] = (run * 100 + seq) as f32;
    f.state[0] = run as f32;
    f
}

fn run_task(run: u64, stamp_ns: u64) -> Box<TaskEmbedding> {
    let mut t = task(1);
    t.header.stamp_ns = stamp_ns;
    t.embedding[0] = 10.0 * run as f32;
    t
}

/// A decision on `memory` + `history` frame seqs, computed at `compute_start_ns` with the
/// content of `frames` and `task` (what the daemon had).
fn decision(
    batch_seq: u64,
    seqs: (&[u64], &[u64]),
    compute_start_ns: u64,
    frames: &[&LatentFrame],
    task: &TaskEmbedding,
) -> Box<DecisionRecord> {
    let mut r = boxed_zeroed::<DecisionRecord>();
    fill_decision(&mut r, batch_seq);
    let (memory, history) = seqs;
    r.n_memory = memory.len() as u32;
    r.memory_frame_seqs[..memory.len()].copy_from_slice(memory);
    r.n_history = history.len() as u32;
    r.history_frame_seqs[..history.len()].copy_from_slice(history);
    r.frame_seq = *history.last().unwrap();
    r.task_seq = task.header.seq;
    r.received_ns = compute_start_ns - 1_000_000;
    r.compute_start_ns = compute_start_ns;
    r.compute_end_ns = compute_start_ns + 20_000_000;
    r.published_ns = compute_start_ns + 21_000_000;
    r.deadline_ns = compute_start_ns + 50_000_000;
    r.model_id = MODEL;
    for c in 0..r.evaluated_candidates as usize {
        r.advantages[c] = score(frames, task, c);
    }
    r
}

fn push_retry<T: weaver_log::PlainData>(sink: &mut RecordSink<T>, value: &T) {
    while !sink.push(value) {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Waits until the logger has written `n` decision records.
fn await_decisions(logger: &Logger, n: u64) {
    await_written(logger, 0, n);
}

/// Waits until the logger has written `n` records of kind `kind` (0 decisions, 1 frames).
fn await_written(logger: &Logger, kind: usize, n: u64) {
    while logger.stats().written[kind] < n {
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn read_all(paths: &[std::path::PathBuf]) -> Vec<weaver_log::read::LogFile> {
    let options = ReadOptions {
        strict: true,
        frames: true,
        tasks: true,
    };
    paths
        .iter()
        .map(|p| read_log(p, options).unwrap())
        .collect()
}

/// Publisher run `run` (its clock starting at `t0_ns`): its task and frames `seqs`.
fn run_inputs(run: u64, t0_ns: u64, seqs: &[u64]) -> (Box<TaskEmbedding>, Vec<Box<LatentFrame>>) {
    let frames = seqs
        .iter()
        .map(|&s| run_frame(run, s, t0_ns + s * 66_000_000))
        .collect();
    (run_task(run, t0_ns), frames)
}

fn refs(frames: &[Box<LatentFrame>]) -> Vec<&LatentFrame> {
    frames.iter().map(|f| &**f).collect()
}

// The camera encoder and the policy restart mid-session: run 2 counts frames and tasks from 1
// again, with other content. A lookup by seq alone answers run 1's decision with run 2's frames
// (the last ones with those seqs in the file) and reports a mismatch the daemon never made.
#[test]
fn a_restarted_publishers_repeated_seqs_replay_against_the_records_each_decision_used() {
    let dir = temp_dir("log-replay-restart");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(10);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let (memory, history) = ([1u64, 2, 3, 4], [5u64, 6]);
    let seqs: Vec<u64> = memory.iter().chain(&history).copied().collect();
    let second = 1_000_000_000;
    for (run, batch_seq) in [(1u64, 1u64), (2, 2)] {
        let t0 = run * 10 * second;
        let task = run_task(run, t0);
        let frames: Vec<Box<LatentFrame>> = seqs
            .iter()
            .map(|&s| run_frame(run, s, t0 + s * 66_000_000))
            .collect();
        push_retry(&mut p.tasks, &task);
        for f in &frames {
            push_retry(&mut p.frames, f);
        }
        let used: Vec<&LatentFrame> = frames.iter().map(|f| &**f).collect();
        let record = decision(batch_seq, (&memory, &history), t0 + second, &used, &task);
        push_retry(&mut p.decisions, &record);
        // Run 2 starts only after run 1's decision is in the file, as on a live system.
        await_decisions(&logger, batch_seq);
    }
    let report = logger.shutdown().unwrap();
    let files: Vec<_> = report
        .files
        .iter()
        .map(|path| {
            read_log(
                path,
                ReadOptions {
                    strict: true,
                    frames: true,
                    tasks: true,
                },
            )
            .unwrap()
        })
        .collect();
    let frames: usize = files.iter().map(|f| f.frames.len()).sum();
    assert_eq!(frames, 2 * seqs.len(), "both runs' frames are in the log");
    let replay = replay_logs(&files, &mut ContentModel);
    assert_eq!(replay.checked, 2, "{replay:?}");
    assert!(replay.all_agree(), "{replay:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

// With frames logged, a rotation must not cut a decision off from its memory: each new file
// starts with the last `memory_window_frames` frames, so every file replays on its own. Without
// them, the first decisions of every later file name frames only the earlier file holds.
#[test]
fn rotation_with_frames_leaves_every_file_replayable_on_its_own() {
    let dir = temp_dir("log-replay-rotate");
    let mut config = LoggerConfig::new(&dir);
    // Uncompressed: each frame adds its full ~120 KiB, so the size check rotates often.
    config.compression = weaver_log::LogCompression::None;
    config.flush_interval = Duration::from_millis(10);
    config.rotate_bytes = 1 << 20;
    // 4 memory frames 2 apart and 2 history frames: the context reaches 4·2 + 2 frames back.
    let (m, stride, n_h) = (4u64, 2u64, 2u64);
    config.memory_window_frames = (m * stride + n_h) as usize;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let task = run_task(1, 1_000);
    push_retry(&mut p.tasks, &task);
    let stamp = |seq: u64| 1_000_000_000 + seq * 66_000_000;
    let mut frames: Vec<Box<LatentFrame>> = Vec::new();
    let n = 60u64;
    for s in 1..=n {
        let frame = run_frame(1, s, stamp(s));
        push_retry(&mut p.frames, &frame);
        frames.push(frame);
        let memory: Vec<u64> = (0..m)
            .map(|j| s.saturating_sub((m - j) * stride).max(1))
            .collect();
        let history: Vec<u64> = (0..n_h)
            .map(|j| (s + j + 1).saturating_sub(n_h).max(1))
            .collect();
        let used: Vec<&LatentFrame> = memory
            .iter()
            .chain(&history)
            .map(|&q| &*frames[q as usize - 1])
            .collect();
        let record = decision(s, (&memory, &history), stamp(s) + 10_000_000, &used, &task);
        push_retry(&mut p.decisions, &record);
        std::thread::sleep(Duration::from_millis(3));
    }
    let report = logger.shutdown().unwrap();
    assert!(
        report.files.len() >= 3,
        "expected several rotations, got {:?}",
        report.files
    );
    let options = ReadOptions {
        strict: true,
        frames: true,
        tasks: true,
    };
    let mut decisions = 0;
    for path in &report.files {
        let file = read_log(path, options).unwrap();
        let in_file = file.decisions.len() as u64;
        decisions += in_file;
        let replay = replay_logs(std::slice::from_ref(&file), &mut ContentModel);
        assert_eq!(replay.checked, in_file, "{}: {replay:?}", path.display());
        assert!(replay.all_agree(), "{} alone: {replay:?}", path.display());
    }
    assert_eq!(decisions, n);
    let all: Vec<_> = report
        .files
        .iter()
        .map(|path| read_log(path, options).unwrap())
        .collect();
    let replay = replay_logs(&all, &mut ContentModel);
    assert_eq!(replay.checked, n);
    assert!(replay.all_agree(), "{replay:?}");
    // The repeated frames keep the files readable by an independent reader.
    let py = python_read(&report.files);
    assert_eq!(py_count(&py, weaver_log::schema::TOPIC_DECISION_RECORD), n);
    let _ = std::fs::remove_dir_all(&dir);
}

// Two orders the logger can produce. (a) The encoder restarts while a decision computes: the new
// run's frames, same seqs, are logged before that decision; they were captured after its compute
// started, so they are not its inputs. (b) A frame that arrives while the logger is writing
// decisions can be logged after the decision that used it: with nothing earlier, the first
// record logged after it (captured before its compute start) is its input.
#[test]
fn a_restart_during_compute_and_a_frame_logged_after_its_decision_still_match() {
    let dir = temp_dir("log-replay-order");
    let mut config = LoggerConfig::new(&dir);
    // The logger sleeps between polls, so what is pushed within one sleep lands in one pass,
    // frames before decisions.
    config.poll_interval = Duration::from_secs(1);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    // Right after its first periodic flush the logger sleeps a whole poll interval.
    while logger.stats().flushes == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let second = 1_000_000_000;
    let (memory, history) = ([1u64, 2, 3, 4], [5u64, 6]);
    let seqs: Vec<u64> = memory.iter().chain(&history).copied().collect();
    let (task1, frames1) = run_inputs(1, 10 * second, &seqs);
    let (task2, mut frames2) = run_inputs(2, 20 * second, &seqs);
    for f in frames1.iter().chain(&frames2) {
        push_retry(&mut p.frames, f);
    }
    push_retry(&mut p.tasks, &task1);
    push_retry(&mut p.tasks, &task2);
    let seqs_of = (&memory[..], &history[..]);
    let d1 = decision(1, seqs_of, 11 * second, &refs(&frames1), &task1);
    let d2 = decision(2, seqs_of, 21 * second, &refs(&frames2), &task2);
    push_retry(&mut p.decisions, &d1);
    push_retry(&mut p.decisions, &d2);
    await_decisions(&logger, 2);
    // (b): decision 3 uses frame 7, which reaches the log only after the decision.
    let frame7 = run_frame(2, 7, 20 * second + 7 * 66_000_000);
    frames2.push(frame7);
    let (memory3, history3) = ([3u64, 4, 5, 6], [6u64, 7]);
    let used: Vec<&LatentFrame> = memory3
        .iter()
        .chain(&history3)
        .map(|&s| &*frames2[s as usize - 1])
        .collect();
    let d3 = decision(3, (&memory3, &history3), 22 * second, &used, &task2);
    push_retry(&mut p.decisions, &d3);
    await_decisions(&logger, 3);
    push_retry(&mut p.frames, &frames2[6]);
    let report = logger.shutdown().unwrap();
    let files = read_all(&report.files);
    assert_eq!(files.len(), 1);
    let placed: Vec<(u64, usize)> = files[0]
        .frames
        .iter()
        .map(|f| (f.record.header.seq, f.decisions_before))
        .collect();
    assert!(
        placed[..12].iter().all(|&(_, before)| before == 0) && placed[12] == (7, 3),
        "the orders under test: both runs' frames before decision 1, frame 7 after decision 3: {placed:?}"
    );
    let replay = replay_logs(&files, &mut ContentModel);
    assert_eq!(replay.checked, 3, "{replay:?}");
    assert!(replay.all_agree(), "{replay:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

// Two daemon runs' files replayed together: each has its own seqs 1.., and log order across
// runs means nothing (both files are index 0). Run 2's decision must not take run 1's frames,
// although run 1 logged them "later" in its file and captured them earlier.
#[test]
fn two_daemon_runs_replayed_together_keep_their_own_frames() {
    let dir = temp_dir("log-replay-sessions");
    let second = 1_000_000_000;
    let (memory, history) = ([1u64, 2, 3, 4], [5u64, 6]);
    let seqs: Vec<u64> = memory.iter().chain(&history).copied().collect();
    let mut files = Vec::new();
    let mut sessions = Vec::new();
    let unix_s = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs()
    };
    let mut started_s = 0;
    for run in [1u64, 2] {
        // A session is named by its UTC start second: start the second run in a later one.
        while unix_s() <= started_s {
            std::thread::sleep(Duration::from_millis(20));
        }
        let (logger, mut p) =
            Logger::start(LoggerConfig::new(&dir), LogContext::default()).unwrap();
        started_s = unix_s();
        let (task, frames) = run_inputs(run, run * 20 * second, &seqs);
        push_retry(&mut p.tasks, &task);
        let mut batch = 0;
        if run == 1 {
            // Run 1 logs 3 fallbacks without model output before its frames.
            let mut r = boxed_zeroed::<DecisionRecord>();
            for _ in 0..3 {
                batch += 1;
                fill_decision(&mut r, batch);
                r.evaluated_candidates = 0;
                push_retry(&mut p.decisions, &r);
            }
            await_decisions(&logger, 3);
        }
        for f in &frames {
            push_retry(&mut p.frames, f);
        }
        await_written(&logger, 1, frames.len() as u64);
        // Run 2 decides 5 times on its frames; its last decision sits after run 1's frames'
        // place in run 1's file.
        for _ in 0..if run == 1 { 1 } else { 5 } {
            batch += 1;
            let d = decision(
                batch,
                (&memory, &history),
                run * 20 * second + second,
                &refs(&frames),
                &task,
            );
            push_retry(&mut p.decisions, &d);
        }
        let report = logger.shutdown().unwrap();
        let logged = read_all(&report.files);
        sessions.push(logged[0].session().unwrap().to_owned());
        files.extend(report.files);
    }
    assert_ne!(sessions[0], sessions[1], "two daemon runs");
    let logs = read_all(&files);
    let replay = replay_logs(&logs, &mut ContentModel);
    assert_eq!((replay.checked, replay.skipped), (6, 3), "{replay:?}");
    assert!(replay.all_agree(), "{replay:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

// The window a new file starts with repeats earlier files' frames; counted towards
// `rotate_bytes`, a window larger than that made every file due at once, so the logger rotated
// at every flush while nothing new arrived. Each file now takes `rotate_bytes` of new content.
#[test]
fn a_frame_window_larger_than_the_rotation_size_does_not_rotate_at_every_flush() {
    let dir = temp_dir("log-replay-window-rotate");
    let mut config = LoggerConfig::new(&dir);
    config.compression = weaver_log::LogCompression::None;
    config.flush_interval = Duration::from_millis(10);
    config.rotate_bytes = 1 << 20;
    config.memory_window_frames = 32;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    push_retry(&mut p.tasks, &run_task(1, 1_000));
    // 12 frames (~1.4 MiB): one rotation's worth, then 40 flush intervals with nothing new.
    for s in 1..=12u64 {
        push_retry(
            &mut p.frames,
            &run_frame(1, s, 1_000_000_000 + s * 66_000_000),
        );
        std::thread::sleep(Duration::from_millis(3));
    }
    std::thread::sleep(Duration::from_millis(400));
    let report = logger.shutdown().unwrap();
    assert!(
        (1..=2).contains(&report.files.len()),
        "rotated {} times for 12 frames: {:?}",
        report.files.len(),
        report.files
    );
    let _ = std::fs::remove_dir_all(&dir);
}
