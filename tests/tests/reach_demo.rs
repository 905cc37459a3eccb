//! `weaver-demo --world reach` end to end (weaverd + the reach world over iceoryx2, both
//! policies): the same seeds give the same outcomes, the recorded outcomes agree with the MCAP
//! log trial by trial, the simulated arm executed exactly the daemon's logged setpoints (each
//! trajectory planned from the state the arm reported, at rest) and those follow the adapter's
//! predicted positions within the stated tolerance, and every logged decision replays bit for
//! bit under both action-slot conventions.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use tests::{program, scratch_dir};
use tools::reach::demo::{CONTROL_STEP_NS, DEFAULT_TIME_SCALE};
use tools::reach::robot::{control_step_sample, TRACKING_TOLERANCE_RAD};
use weaver_log::read::ReadOptions;
use weaver_log::record::{motion_kind, DecisionRecord};

const EPISODES: &str = "3";
const SEED: &str = "1000";

fn reach_dir() -> std::path::PathBuf {
    tests::repo_root().join("../shared/reach-world")
}

fn run_demo(out: &Path, alignment: &str) -> Vec<serde_json::Value> {
    run_episodes(out, alignment, SEED, EPISODES)
}

fn run_episodes(out: &Path, alignment: &str, seed: &str, episodes: &str) -> Vec<serde_json::Value> {
    let run = Command::new(program("weaver-demo"))
        .args(["--world", "reach", "--episodes", episodes, "--seed", seed])
        .args(["--alignment", alignment, "--out"])
        .arg(out)
        .output()
        .expect("run weaver-demo");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "weaver-demo --world reach failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("fallbacks 0, late 0"), "{stdout}");
    assert!(stdout.contains(&format!("trials: {episodes}")), "{stdout}");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("outcomes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // Every line names the run's settings, weaverd's build from its log.
    for l in &lines {
        let s = &l["settings"];
        assert_eq!(s["alignment"], alignment, "{l}");
        assert_eq!(s["time_scale"], DEFAULT_TIME_SCALE, "{l}");
        let sha = s["weaverd_git_sha"].as_str().unwrap();
        assert!(sha.len() == 40 && sha != "unknown", "{l}");
    }
    lines
}

/// Per trial id, the published decisions in batch order, from the MCAP log.
fn logged_decisions(log: &Path) -> BTreeMap<u64, Vec<Box<DecisionRecord>>> {
    let files = tools::audit::load(&[log.to_path_buf()], ReadOptions::strict()).unwrap();
    let mut by_trial: BTreeMap<u64, Vec<Box<DecisionRecord>>> = BTreeMap::new();
    for f in files {
        for r in f.decisions {
            if r.late == 0 {
                by_trial.entry(r.trial_id).or_default().push(r);
            }
        }
    }
    for v in by_trial.values_mut() {
        v.sort_by_key(|r| r.batch_seq);
    }
    by_trial
}

fn q7(v: &serde_json::Value) -> [f64; 7] {
    let a = v.as_array().unwrap();
    std::array::from_fn(|j| a[j].as_f64().unwrap())
}

/// The arm executed each decision's logged setpoints: it ends exactly at the sample due at its
/// last executed control step, and each trajectory starts at rest at the state the arm reached
/// (the daemon re-plans from the reported state, in f32); the executed steps lie within the
/// stated tolerance of the adapter's predictions.
fn check_setpoints_followed(outcomes: &[serde_json::Value], log: &Path) {
    let logged = logged_decisions(log);
    let step_ns = CONTROL_STEP_NS * DEFAULT_TIME_SCALE;
    let mut decisions = 0;
    for o in outcomes.iter().filter(|o| o["policy"] == "planned") {
        let trial = o["trial_id"].as_u64().unwrap();
        let records = &logged[&trial];
        let trace = o["trace"].as_array().unwrap();
        assert_eq!(records.len(), trace.len(), "trial {trial}");
        for (i, (r, d)) in records.iter().zip(trace).enumerate() {
            let t = &r.trajectory;
            let (start, end) = (q7(&d["start_q_rad"]), q7(&d["end_q_rad"]));
            let steps = d["steps"].as_u64().unwrap() as usize;
            assert!(t.n_samples > 1, "trial {trial} decision {i}: no setpoints");
            for (j, sj) in start.iter().enumerate() {
                assert!(
                    (t.position(0)[j] - sj).abs() <= 1e-6 * sj.abs().max(1.0),
                    "trial {trial} decision {i}: trajectory starts at {} not at the arm's {}",
                    t.position(0)[j],
                    sj
                );
                assert_eq!(t.velocity(0)[j], 0.0, "trial {trial} decision {i}");
            }
            let due =
                control_step_sample(steps, step_ns, t.period_ns).min(t.n_samples as usize - 1);
            // Exact up to JSON's f64 parsing (serde_json without `float_roundtrip`: 1 ulp).
            for (j, ej) in end.iter().enumerate() {
                assert!(
                    (t.position(due)[j] - ej).abs() <= 1e-15 * ej.abs().max(1.0),
                    "trial {trial} decision {i}: the arm ended at {end:?}, not on setpoint {due} {:?}",
                    &t.position(due)[..7]
                );
            }
            // The setpoint planner's report, logged beside the trajectory, agrees with it: a
            // chunk, kept whole enough for the steps the arm executed, no brake, and the joints
            // at rest from the sample it names on.
            let m = &r.motion;
            assert_eq!(
                m.kind,
                motion_kind::CHUNK,
                "trial {trial} decision {i}: {m:?}"
            );
            assert!(
                m.targets_used as usize >= steps,
                "trial {trial} decision {i}: {m:?}"
            );
            assert_eq!(m.braked, 0, "trial {trial} decision {i}: {m:?}");
            let rest = m.joints_at_rest_sample as usize;
            assert!(rest > 0 && rest < t.n_samples as usize, "{m:?}");
            assert!(
                (rest..t.n_samples as usize).all(|k| t.velocity(k)[..7].iter().all(|v| *v == 0.0))
                    && t.velocity(rest - 1)[..7].iter().any(|v| *v != 0.0),
                "trial {trial} decision {i}: the joints come to rest at sample {rest}"
            );
            let gap = d["max_gap_rad"].as_f64().unwrap();
            assert!(
                gap <= TRACKING_TOLERANCE_RAD,
                "trial {trial} decision {i}: gap {gap}"
            );
            if i + 1 < trace.len() {
                assert_eq!(steps, 9, "only the last decision of an episode ends early");
                assert_eq!(q7(&trace[i + 1]["start_q_rad"]), end);
            }
            decisions += 1;
        }
    }
    assert!(decisions >= 3, "{decisions}");
}

/// Per trial id, the chosen index of every published decision, from the MCAP log.
fn logged_choices(log: &Path) -> BTreeMap<u64, Vec<u64>> {
    let files = tools::audit::load(&[log.to_path_buf()], ReadOptions::strict()).unwrap();
    let mut by_trial: BTreeMap<u64, Vec<(u64, u64)>> = BTreeMap::new();
    for f in &files {
        for r in &f.decisions {
            if r.late == 0 {
                by_trial
                    .entry(r.trial_id)
                    .or_default()
                    .push((r.batch_seq, r.chosen_index as u64));
            }
        }
    }
    by_trial
        .into_iter()
        .map(|(t, mut v)| {
            v.sort();
            (t, v.into_iter().map(|(_, c)| c).collect())
        })
        .collect()
}

fn replay(log: &Path) {
    let out = Command::new(program("weaver-audit"))
        .args(["replay", "--model"])
        .arg(reach_dir().join("model/model.safetensors"))
        .arg(log)
        .output()
        .expect("run weaver-audit replay");
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "replay: {report}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(report.contains(" 0 mismatches"), "{report}");
    assert!(!report.contains("replayed 0 decisions"), "{report}");
}

fn check_against_log(outcomes: &[serde_json::Value], log: &Path) {
    let logged = logged_choices(log);
    let planned: Vec<_> = outcomes
        .iter()
        .filter(|o| o["policy"] == "planned")
        .collect();
    assert_eq!(planned.len(), 3);
    assert_eq!(logged.len(), 3, "one trial per episode: {logged:?}");
    for o in &planned {
        let trial = o["trial_id"].as_u64().unwrap();
        let chosen: Vec<u64> = o["chosen"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap())
            .collect();
        assert_eq!(chosen.len() as u64, o["decisions"].as_u64().unwrap());
        assert_eq!(logged.get(&trial), Some(&chosen), "trial {trial}");
        // An episode ends at success or after 8 decisions.
        assert!(o["reached"].as_bool().unwrap() || chosen.len() == 8, "{o}");
    }
    let base: Vec<_> = outcomes.iter().filter(|o| o["policy"] == "base").collect();
    assert_eq!(base.len(), 3);
    for (p, b) in planned.iter().zip(&base) {
        assert_eq!(p["seed"], b["seed"]);
        assert!(b["chosen"].as_array().unwrap().iter().all(|c| c == 0));
    }
}

#[test]
fn the_reach_demo_is_deterministic_consistent_with_its_log_and_replays_bit_exactly() {
    let (a, b) = (scratch_dir("reach-a"), scratch_dir("reach-b"));
    let first = run_demo(&a, "training");
    let second = run_demo(&b, "training");
    assert_eq!(first, second, "same seeds, same outcomes");
    check_against_log(&first, &a.join("mcap"));
    check_setpoints_followed(&first, &a.join("mcap"));
    replay(&a.join("mcap"));

    let r = scratch_dir("reach-ref");
    let reference = run_demo(&r, "reference");
    check_against_log(&reference, &r.join("mcap"));
    check_setpoints_followed(&reference, &r.join("mcap"));
    replay(&r.join("mcap"));
    // The base policy does not depend on the planner's convention (only the settings its
    // lines record differ).
    let base = |v: &[serde_json::Value]| {
        v.iter()
            .filter(|o| o["policy"] == "base")
            .map(|o| {
                let mut o = o.clone();
                o.as_object_mut().unwrap().remove("settings");
                o
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(base(&first), base(&reference));
}

/// A planned episode depends on its seed alone: episode 1001 run by itself plans exactly what it
/// planned as the second episode of a run from seed 1000 (the same noise seeds, advantages and
/// choices; only its trial id differs), as a user re-running one episode of a long run expects.
#[test]
fn a_planned_episode_depends_only_on_its_seed() {
    let (a, b) = (scratch_dir("reach-two"), scratch_dir("reach-alone"));
    let two = run_episodes(&a, "training", "1000", "2");
    let alone = run_episodes(&b, "training", "1001", "1");
    let planned = |v: &[serde_json::Value], seed: u64| {
        v.iter()
            .find(|o| o["policy"] == "planned" && o["seed"] == seed)
            .cloned()
            .unwrap()
    };
    let (inside, by_itself) = (planned(&two, 1001), planned(&alone, 1001));
    assert_eq!(inside["chosen"], by_itself["chosen"]);
    assert_eq!(inside["trace"], by_itself["trace"]);
    assert_eq!(inside["reached"], by_itself["reached"]);
    let scores = |log: &Path, trial: u64| -> Vec<(u64, Vec<u32>, u32)> {
        logged_decisions(log)[&trial]
            .iter()
            .map(|r| {
                let advantages = r.advantages().iter().map(|x| x.to_bits()).collect();
                (r.noise_seed, advantages, r.chosen_index)
            })
            .collect()
    };
    let (trial_inside, trial_alone) = (
        inside["trial_id"].as_u64().unwrap(),
        by_itself["trial_id"].as_u64().unwrap(),
    );
    assert_eq!(
        scores(&a.join("mcap"), trial_inside),
        scores(&b.join("mcap"), trial_alone)
    );
}
