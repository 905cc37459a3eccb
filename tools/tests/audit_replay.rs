//! `weaver-audit replay` with the real model: a decision computed by the world model on the
//! weaver-tiny-steer fixture inputs with a seed, logged by the real logger (frames, task, record,
//! model config and norm stats attachments), replays bit for bit; a one-bit change in a logged
//! advantage is reported as a mismatch with exit 1.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::STATE_DIM;
use shm_types::{DecisionReason, LatentFrame, TaskEmbedding};
use weaver_log::record::{schedule, DecisionRecord};
use weaver_log::{attachment_names, boxed_zeroed, LogAttachment, LogContext, Logger, LoggerConfig};
use weaver_model::config::ModelConfig;
use weaver_model::{
    imagine_and_score, NoiseSource, PlanInputs, PlanSettings, ScheduleKind, WeaverModel, Workspace,
};
use weaver_motion::adapter::norm_stats::NormStats;

const SEED: u64 = 0x5EED_0001;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared")
}

fn temp_dir(name: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn f32s(t: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f32> {
    let view = t
        .tensor(name)
        .unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    view.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// Logs one model decision; `tamper` may change the record before it is logged.
fn logged_decision(dir: &Path, tamper: impl FnOnce(&mut DecisionRecord)) -> PathBuf {
    logged_decision_by(dir, &[], tamper)
}

/// As [`logged_decision`], with `metadata` in the log's context (`backend`,
/// `advantage_threshold`, …). Each call is its own logger run: its own session.
fn logged_decision_by(
    dir: &Path,
    metadata: &[(&str, &str)],
    tamper: impl FnOnce(&mut DecisionRecord),
) -> PathBuf {
    logged_decision_with(dir, metadata, false, tamper)
}

/// The action adapter the daemon would run with the fixture's norm stats.
fn adapter() -> weaver_motion::adapter::ActionAdapter {
    let norm =
        std::fs::read_to_string(shared().join("fixtures/adapter/norm_stats_relabel.json")).unwrap();
    weaver_decision::replay::load_adapter(&adapter_weights(), &norm).unwrap()
}

fn adapter_weights() -> PathBuf {
    shared().join("weights/weaver-action-adapter/model2_15_14.pth")
}

/// As [`logged_decision_by`]; with `from_chunks`, the candidates' fed actions are what the
/// planner makes of the record's chunks (the action adapter, from the newest history frame's
/// state) instead of the fixture's.
fn logged_decision_with(
    dir: &Path,
    metadata: &[(&str, &str)],
    from_chunks: bool,
    tamper: impl FnOnce(&mut DecisionRecord),
) -> PathBuf {
    let fx = shared().join("fixtures/weaver-tiny-steer");
    let yaml = std::fs::read_to_string(fx.join("config.yaml")).unwrap();
    let norm_json =
        std::fs::read_to_string(shared().join("fixtures/adapter/norm_stats_relabel.json")).unwrap();
    let cfg = ModelConfig::from_yaml_str(&yaml).unwrap();
    let model = WeaverModel::load(cfg.clone(), fx.join("model.safetensors")).unwrap();
    let norm = NormStats::from_json_str(&norm_json).unwrap();
    let bytes = std::fs::read(fx.join("inputs.safetensors")).unwrap();
    let inputs = safetensors::SafeTensors::deserialize(&bytes).unwrap();

    let (m, nh, h, b) = (cfg.n_memory, cfg.n_history, 3usize, 4usize);
    let pf = cfg.patches * cfg.features;
    let frame_len = cfg.views.len() * pf;
    // Frames 1..=m are memory, m+1..=m+nh history: latents from the fixture, raw states chosen
    // so that normalising them gives the fixture's normalised states (up to rounding).
    let mut frames: Vec<Box<LatentFrame>> = Vec::new();
    let mut states_norm = Vec::new();
    let mut latents = Vec::new();
    for (group, count) in [("memory", m), ("context", nh)] {
        let views: Vec<Vec<f32>> = cfg
            .views
            .iter()
            .map(|v| f32s(&inputs, &format!("{group}.{v}")))
            .collect();
        let states = f32s(&inputs, &format!("{group}.states"));
        for j in 0..count {
            let mut f = boxed_zeroed::<LatentFrame>();
            f.header = MessageHeader::new(
                MessageKind::LatentFrame,
                frames.len() as u64 + 1,
                1_000 + frames.len() as u64,
            );
            f.n_views = cfg.views.len() as u32;
            f.tokens_per_view = cfg.patches as u32;
            f.features_per_token = cfg.features as u32;
            for (v, view) in views.iter().enumerate() {
                f.latents[v * pf..(v + 1) * pf].copy_from_slice(&view[j * pf..(j + 1) * pf]);
            }
            for k in 0..STATE_DIM {
                let (mean, std) = (norm.state_mean[k] as f32, norm.state_std[k] as f32);
                f.state[k] = states[j * STATE_DIM + k] * (std + 1e-8) + mean;
                states_norm.push((f.state[k] - mean) / (std + 1e-8));
            }
            latents.extend_from_slice(&f.latents[..frame_len]);
            frames.push(f);
        }
    }
    let history_actions = f32s(&inputs, "history_actions");
    let mut candidate_actions = f32s(&inputs, "candidate_actions");
    let task_vec = f32s(&inputs, "task");
    let mut batch = boxed_zeroed::<shm_types::CandidateBatch>();
    if from_chunks {
        batch.n_candidates = b as u32;
        batch.n_steps = 15;
        for c in 0..b {
            for k in 0..15 {
                let i = shm_types::CandidateBatch::index(c, k, 0);
                for (j, x) in batch.chunks[i..i + 8].iter_mut().enumerate() {
                    *x = 0.3 * ((c * 31 + k * 7 + j) as f32).sin();
                }
            }
        }
        let mut adapted = weaver_motion::adapter::AdapterOutput::default();
        let start = frames.last().unwrap().state;
        weaver_decision::executor::adapt(&mut adapter(), &batch, &start, &mut adapted).unwrap();
        for c in 0..b {
            candidate_actions[c * h * STATE_DIM..(c + 1) * h * STATE_DIM]
                .copy_from_slice(&adapted.candidate_actions_norm(c)[..h * STATE_DIM]);
        }
    }

    let plan_inputs = PlanInputs {
        memory_latents: &latents[..m * frame_len],
        memory_states: &states_norm[..m * STATE_DIM],
        history_latents: &latents[m * frame_len..],
        history_states: &states_norm[m * STATE_DIM..],
        history_actions: &history_actions,
        task: &task_vec,
        candidate_actions: &candidate_actions,
        last_history_actions: None,
    };
    let settings = PlanSettings {
        batch: b,
        horizon_frames: h,
        denoise_steps: cfg.val_steps,
        stagger_width: cfg.stagger,
        schedule: cfg.schedule,
        use_kv_cache: true,
        // Written at 2 threads, replayed by weaver-audit on 1: bit-exact at any thread count.
        threads: 2,
    };
    let mut ws = Workspace::new(&model, b, h);
    let scores = imagine_and_score(
        &model,
        &mut ws,
        &plan_inputs,
        &NoiseSource::Seeded(SEED),
        &settings,
        &AtomicBool::new(false),
    )
    .unwrap();

    let mut r = boxed_zeroed::<DecisionRecord>();
    r.clear();
    r.batch_seq = 1;
    r.frame_seq = frames.len() as u64;
    r.received_ns = 10_000;
    r.deadline_ns = 90_000_000;
    r.compute_start_ns = 11_000;
    r.compute_end_ns = 50_000;
    r.published_ns = 60_000;
    r.noise_seed = SEED;
    r.task_seq = 1;
    r.reason = DecisionReason::Best as u32;
    r.chosen_index = scores.best as u32;
    r.model_reason = r.reason;
    r.model_chosen_index = r.chosen_index;
    r.n_candidates = b as u32;
    r.evaluated_candidates = b as u32;
    r.n_memory = m as u32;
    r.n_history = nh as u32;
    r.horizon_frames = h as u32;
    r.n_frames = (nh + h) as u32;
    r.denoise_steps = cfg.val_steps as u32;
    r.stagger_width = cfg.stagger as u32;
    r.schedule = match cfg.schedule {
        ScheduleKind::Linear => schedule::LINEAR,
        ScheduleKind::Cosine => schedule::COSINE,
        ScheduleKind::Power { .. } => schedule::POWER,
        ScheduleKind::Sigmoid { .. } => schedule::SIGMOID,
    };
    r.discount = cfg.discount as f32;
    r.model_id = model.model_id();
    r.n_steps = batch.n_steps;
    r.chunks = batch.chunks;
    r.advantages[..b].copy_from_slice(&ws.advantages()[..b]);
    for j in 0..m {
        r.memory_frame_seqs[j] = j as u64 + 1;
    }
    for j in 0..nh {
        r.history_frame_seqs[j] = (m + j) as u64 + 1;
    }
    r.history_actions[..nh * STATE_DIM].copy_from_slice(&history_actions);
    for c in 0..b {
        for f in 0..nh + h {
            let src = if f < nh {
                &history_actions[f * STATE_DIM..(f + 1) * STATE_DIM]
            } else {
                &candidate_actions[(c * h + f - nh) * STATE_DIM..(c * h + f - nh + 1) * STATE_DIM]
            };
            let i = DecisionRecord::wm_action_index(c, f, 0);
            r.wm_actions[i..i + STATE_DIM].copy_from_slice(src);
        }
    }
    tamper(&mut r);

    let mut task = boxed_zeroed::<TaskEmbedding>();
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, 500);
    task.embedding_len = task_vec.len() as u32;
    task.embedding[..task_vec.len()].copy_from_slice(&task_vec);

    let context = LogContext {
        metadata: metadata
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        attachments: vec![
            LogAttachment {
                name: attachment_names::MODEL_CONFIG.into(),
                media_type: "application/yaml".into(),
                data: yaml.into_bytes(),
            },
            LogAttachment {
                name: attachment_names::NORM_STATS.into(),
                media_type: "application/json".into(),
                data: norm_json.into_bytes(),
            },
        ],
    };
    let (logger, mut p) = Logger::start(LoggerConfig::new(dir), context).unwrap();
    assert!(p.tasks.push(&task));
    for f in &frames {
        assert!(p.frames.push(f));
    }
    assert!(p.decisions.push(&r));
    logger.shutdown().unwrap().files[0].clone()
}

fn replay(file: &Path) -> std::process::Output {
    replay_with(file, &[])
}

fn replay_with(file: &Path, args: &[&str]) -> std::process::Output {
    let model = shared().join("fixtures/weaver-tiny-steer/model.safetensors");
    Command::new(env!("CARGO_BIN_EXE_weaver-audit"))
        .args([
            "replay",
            file.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
        ])
        .args(args)
        .output()
        .unwrap()
}

/// Replays `path`, asserts that weaver-audit agreed (exit 0, `label` in the message), and
/// returns its report.
fn replay_agrees(path: &Path, label: &str) -> String {
    let out = replay(path);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{label}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn a_logged_model_decision_replays_bit_for_bit() {
    let file = logged_decision(&temp_dir("audit-replay-model"), |_| {});
    let stdout = replay_agrees(&file, "one decision");
    assert!(
        stdout.contains("replayed 1 decisions") && stdout.contains("0 mismatches"),
        "{stdout}"
    );
}

#[test]
fn a_one_bit_difference_is_a_mismatch_with_exit_1() {
    let file = logged_decision(&temp_dir("audit-replay-tampered"), |r| {
        r.advantages[1] = f32::from_bits(r.advantages[1].to_bits() ^ 1);
    });
    let out = replay(&file);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("MISMATCH batch 1 advantages[1]"),
        "{stdout}"
    );
}

// Replay compares bit for bit, which only the CPU backend can be held to: a log that says its
// decisions came from another backend is refused with the reason (exit 2), not reported as a
// mismatch per decision; a log that says cpu replays.
#[test]
fn a_log_of_another_backend_is_refused_not_reported_as_mismatches() {
    let cuda = logged_decision_by(
        &temp_dir("audit-replay-cuda"),
        &[("backend", "cuda")],
        |_| {},
    );
    let out = replay(&cuda);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cuda backend"), "{stderr}");
    let cpu = logged_decision_by(&temp_dir("audit-replay-cpu"), &[("backend", "cpu")], |_| {});
    let out = replay(&cpu);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// What the outbox writes when the model's choice cannot be executed: the smoother could not
// plan it (`fallback_unplannable`) or the trajectory failed the self-check
// (`fallback_compute_fault`), and a hold went out as candidate 0. The model's own choice is in
// the record beside it: replay checks that choice and the relabel, not a mismatch.
#[test]
fn an_unplannable_or_self_refused_choice_replays_as_agreeing() {
    for (name, relabel) in [
        ("unplannable", DecisionReason::FallbackUnplannable),
        ("self-refused", DecisionReason::FallbackComputeFault),
    ] {
        let file = logged_decision(&temp_dir(&format!("audit-replay-{name}")), |r| {
            r.reason = relabel as u32;
            r.chosen_index = 0;
        });
        let stdout = replay_agrees(&file, name);
        assert!(
            stdout.contains("replayed 1 decisions")
                && stdout.contains("0 mismatches")
                && stdout.contains("1 relabelled"),
            "{name}: {stdout}"
        );
    }
}

// The model's recorded choice is checked like any other: a record whose model choice differs
// from what the scores give is a mismatch, relabelled or not; and a relabel the outbox never
// makes (a hold that is not candidate 0, or to a reason that is not a hold's) is one too.
#[test]
fn a_wrong_model_choice_or_an_impossible_relabel_is_a_mismatch() {
    let wrong = logged_decision(&temp_dir("audit-replay-model-choice"), |r| {
        r.model_chosen_index = (r.model_chosen_index + 1) % 4;
        r.reason = DecisionReason::FallbackUnplannable as u32;
        r.chosen_index = 0;
    });
    let out = replay(&wrong);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("MISMATCH batch 1 model_chosen_index"),
        "{stdout}"
    );
    let impossible = logged_decision(&temp_dir("audit-replay-relabel"), |r| {
        r.reason = DecisionReason::FallbackNoTask as u32;
    });
    let out = replay(&impossible);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("MISMATCH batch 1 reason"), "{stdout}");
}

// Two daemon runs in one folder (what /var/log/weaver becomes), the second with an advantage
// threshold its decision fell below: each session replays with its own logged setup.
#[test]
fn each_session_replays_with_its_own_threshold() {
    let dir = temp_dir("audit-replay-sessions");
    logged_decision_by(&dir, &[("advantage_threshold", "none")], |_| {});
    logged_decision_by(&dir, &[("advantage_threshold", "1e9")], |r| {
        r.reason = DecisionReason::FallbackLowAdvantage as u32;
        r.chosen_index = 0;
        r.model_reason = r.reason;
        r.model_chosen_index = 0;
    });
    let stdout = replay_agrees(&dir, "two sessions");
    assert!(
        stdout.contains("replayed 2 decisions") && stdout.contains("0 mismatches"),
        "{stdout}"
    );
}

/// Copies the MCAP file `src` to `dst` record by record, each message through `edit(topic,
/// data)`: `None` leaves it out, `Some(bytes)` writes those instead.
fn rewrite(src: &Path, dst: &Path, mut edit: impl FnMut(&str, &[u8]) -> Option<Vec<u8>>) {
    use mcap::records::Record;
    let bytes = std::fs::read(src).unwrap();
    let out = std::io::BufWriter::new(std::fs::File::create(dst).unwrap());
    let mut w = weaver_log::write_options(weaver_log::LogCompression::Lz4, 128 * 1024)
        .create(out)
        .unwrap();
    let mut schemas = std::collections::BTreeMap::new();
    let mut channels = std::collections::BTreeMap::new();
    let mut visit = |record: Record<'_>| -> Result<(), weaver_log::read::LogReadError> {
        match record {
            Record::Schema { header, data } => {
                let id = w.add_schema(&header.name, &header.encoding, &data).unwrap();
                schemas.insert(header.id, id);
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
                let id = w
                    .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
                    .unwrap();
                channels.insert(c.id, (id, c.topic));
            }
            Record::Message { header, data } => {
                let (id, topic) = &channels[&header.channel_id];
                if let Some(data) = edit(topic, &data) {
                    let header = mcap::records::MessageHeader {
                        channel_id: *id,
                        ..header
                    };
                    w.write_to_known_channel(&header, &data).unwrap();
                }
            }
            Record::Metadata(m) => w.write_metadata(&m).unwrap(),
            Record::Attachment { header, data, .. } => w
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .unwrap(),
            _ => {}
        }
        Ok(())
    };
    weaver_log::read::visit_records(&bytes, true, &mut visit).unwrap();
    w.finish().unwrap();
}

// A log copied without its decision records (an export that kept the summaries, a filter gone
// wrong) replayed nothing, and said `replayed 0 decisions … 0 mismatches` with exit 0: every
// decision with a summary but no record is one that cannot be replayed.
#[test]
fn a_log_without_its_decision_records_does_not_replay_as_agreeing() {
    let dir = temp_dir("audit-replay-no-records");
    let file = logged_decision(&dir, |_| {});
    let stripped = dir.join("stripped.mcap");
    rewrite(&file, &stripped, |topic, data| {
        (topic != weaver_log::schema::TOPIC_DECISION_RECORD).then(|| data.to_vec())
    });
    let out = replay(&stripped);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("not replayable: batch 1: the log has its /planner/decision summary but not its /planner/decision_record"),
        "{stdout}"
    );
    assert!(
        stdout.contains("NOTHING VERIFIED: the logs hold 1 decisions"),
        "{stdout}"
    );
}

// The logger counts the decisions it could not write (`/log/stats`: dropped by a full queue,
// lost to I/O): the log has no record of them, so they are not replayable, even though every
// decision it holds agrees.
#[test]
fn decisions_the_logger_counted_lost_are_not_replayable() {
    let dir = temp_dir("audit-replay-lost");
    let file = logged_decision(&dir, |_| {});
    let lossy = dir.join("lossy.mcap");
    rewrite(&file, &lossy, |topic, data| {
        if topic != weaver_log::schema::TOPIC_LOG_STATS {
            return Some(data.to_vec());
        }
        let mut stats: serde_json::Value = serde_json::from_slice(data).unwrap();
        stats["dropped"]["decisions"] = 2.into();
        stats["lost"]["decisions"] = 1.into();
        Some(serde_json::to_vec(&stats).unwrap())
    });
    let out = replay(&lossy);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("replayed 1 decisions") && stdout.contains("3 not replayable"),
        "{stdout}"
    );
    assert!(
        stdout.contains("not replayable: 2 decisions of session ")
            && stdout.contains("dropped by the logger"),
        "{stdout}"
    );
    assert!(
        stdout.contains("not replayable: 1 decisions of session ")
            && stdout.contains("lost by the logger to I/O failures"),
        "{stdout}"
    );
}

// The fed actions are in the record beside the chunks they were made of, and replay took them
// as logged: every chunk overwritten with 7.0 still replayed with 0 mismatches. With the action
// adapter, replay derives them from the chunks as the planner does and compares bit for bit.
#[test]
fn chunks_that_are_not_the_ones_scored_are_a_mismatch() {
    let weights = adapter_weights();
    let adapter = ["--adapter", weights.to_str().unwrap()];
    let good = logged_decision_with(&temp_dir("audit-replay-chunks"), &[], true, |_| {});
    let out = replay_with(&good, &adapter);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(
        stdout.contains("0 mismatches")
            && stdout.contains("derived from the logged chunks (action adapter) and compared bit for bit: 1 decisions"),
        "{stdout}"
    );

    let tampered = logged_decision_with(&temp_dir("audit-replay-chunks-7"), &[], true, |r| {
        r.chunks.fill(7.0);
    });
    let out = replay_with(&tampered, &adapter);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("MISMATCH batch 1 wm_actions["), "{stdout}");
    // Without the adapter nothing says the chunks agree.
    let out = replay(&tampered);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("taken as logged, not checked against the chunks: 1 decisions"),
        "{stdout}"
    );
}
