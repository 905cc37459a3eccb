//! Tests of the demo's settings, its argument checks and its exit rule (demo.rs).

use super::*;

fn report(daemon_exit: Option<i32>, fallbacks: u64, base_unplannable: u64) -> ReachReport {
    ReachReport {
        planned: Vec::new(),
        base: Vec::new(),
        daemon: DaemonStats {
            fallbacks,
            ..Default::default()
        },
        base_tracking: TrackingStats::default(),
        base_unplannable,
        planned_wall_s: 1.0,
        log_dir: PathBuf::from("mcap"),
        daemon_exit,
    }
}

/// The check of a run that passed.
fn passed() -> RunCheck {
    RunCheck {
        daemon_exit: Some(0),
        ..RunCheck::default()
    }
}

fn args(episodes: usize, time_scale: u64) -> ReachArgs {
    ReachArgs {
        episodes,
        seed: 1000,
        alignment: "training".into(),
        reach_dir: None,
        threads: 1,
        time_scale,
        pool: Vec::new(),
        pool_unchecked: false,
    }
}

#[test]
fn an_out_of_range_time_scale_or_no_episodes_is_refused_not_clamped() {
    let demo = |e, t| args(e, t).demo("weaverd".into(), "out".into());
    for t in [0, 11, 100] {
        let err = demo(1, t).unwrap_err();
        assert!(err.contains(&format!("--time-scale {t}")), "{err}");
    }
    assert_eq!(demo(1, 10).unwrap().time_scale, 10);
    assert_eq!(demo(1, 1).unwrap().time_scale, 1);
    assert!(demo(0, 4).unwrap_err().contains("--episodes 0"));
}

/// Batch seqs number each episode's decisions from its seed: strictly increasing over the
/// seeds of a run whatever each episode's length, and a run whose numbers would pass u64 is
/// refused before it starts.
#[test]
fn batch_seqs_follow_the_seed_and_overflow_is_refused() {
    assert_eq!(batch_seq(1000, 0), Some(8001));
    assert_eq!(batch_seq(1000, MAX_DECISIONS - 1), Some(8008));
    assert!(batch_seq(1000, MAX_DECISIONS - 1) < batch_seq(1001, 0));
    assert_eq!(batch_seq(u64::MAX / 8 + 1, 0), None);
    let mut a = args(2, 4);
    a.seed = u64::MAX / 8;
    assert!(a
        .demo("weaverd".into(), "out".into())
        .unwrap_err()
        .contains("--seed"));
    a.seed = u64::MAX;
    assert!(a.demo("weaverd".into(), "out".into()).is_err());
}

/// Every outcome line carries its run's settings, and `--pool` reads them back: two runs
/// that differ only in the alignment do not pool.
#[test]
fn outcome_lines_carry_the_settings_and_runs_of_other_settings_do_not_pool() {
    let dir = std::env::temp_dir().join(format!("reach-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let demo = args(1, 4).demo("weaverd".into(), dir.clone()).unwrap();
    let training = demo.settings(&dir.join("no-log")).unwrap();
    assert_eq!(training.weaverd_git_sha, "unknown");
    assert_eq!(training.model_sha256.len(), 64);
    let reference = RunSettings {
        alignment: "reference".into(),
        ..training.clone()
    };
    let ep = Episode::new(1000);
    let mut paths = Vec::new();
    for (name, s) in [("t.jsonl", &training), ("r.jsonl", &reference)] {
        let lines: String = ["planned", "base"]
            .map(|p| {
                let r = EpisodeRecord::of(p, 1, &ep, Vec::new(), s, &passed());
                serde_json::to_string(&r).unwrap() + "\n"
            })
            .concat();
        assert!(
            lines.contains(&format!("\"alignment\":\"{}\"", s.alignment)),
            "{lines}"
        );
        paths.push(dir.join(name));
        std::fs::write(&paths[paths.len() - 1], lines).unwrap();
    }
    assert_eq!(
        super::super::outcomes::pool(&paths[..1]).unwrap().episodes,
        1
    );
    assert!(matches!(
        super::super::outcomes::pool(&paths),
        Err(super::super::outcomes::PoolError::Mixed {
            field: "alignment",
            ..
        })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A base decision executed as a hold fails the run as a planned fallback does: either
/// side's result would no longer be its policy's.
#[test]
fn a_base_policy_hold_fails_the_demo_like_a_planned_fallback() {
    assert_eq!(report(Some(0), 0, 0).check(), Ok(()));
    let planned = report(Some(0), 1, 0).check().unwrap_err();
    assert!(planned.contains("fallbacks 1"), "{planned}");
    let base = report(Some(0), 0, 1).check().unwrap_err();
    assert!(base.contains("base unplannable 1"), "{base}");
    assert!(report(Some(1), 0, 0).check().is_err());
}

/// Each line records whether its run passed the check and by which counters, so a failed
/// run's outcomes cannot be pooled as a comparison.
#[test]
fn outcome_lines_record_whether_their_run_passed_its_check() {
    let dir = std::env::temp_dir().join(format!("reach-valid-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let demo = args(1, 4).demo("weaverd".into(), dir.clone()).unwrap();
    let settings = demo.settings(&dir.join("no-log")).unwrap();
    let ep = Episode::new(1000);
    let mut failed = report(Some(0), 1, 0).run_check();
    failed.late = 2;
    let line = |p, check: &RunCheck| {
        serde_json::to_string(&EpisodeRecord::of(p, 1, &ep, Vec::new(), &settings, check)).unwrap()
            + "\n"
    };
    let text = line("planned", &failed) + &line("base", &failed);
    assert!(text.contains("\"run_valid\":false"), "{text}");
    assert!(text.contains("\"fallbacks\":1,\"late\":2"), "{text}");
    let path = dir.join("failed.jsonl");
    std::fs::write(&path, text).unwrap();
    let err = super::super::outcomes::pool(&[&path])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("failed.jsonl:1") && err.contains("fallbacks 1, late 2"),
        "{err}"
    );
    let ok = line("planned", &passed()) + &line("base", &passed());
    assert!(ok.contains("\"run_valid\":true"), "{ok}");
    std::fs::write(&path, ok).unwrap();
    assert_eq!(super::super::outcomes::pool(&[&path]).unwrap().episodes, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run that fails before writing its outcomes leaves none behind: an earlier run's file in
/// the same folder would be taken (and pooled) for this one's.
#[test]
fn a_failed_run_leaves_no_earlier_outcomes_in_its_folder() {
    let dir = std::env::temp_dir().join(format!("reach-stale-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let stale = dir.join("outcomes.jsonl");
    std::fs::write(
        &stale,
        "{\"policy\":\"base\",\"seed\":1,\"reached\":true}\n",
    )
    .unwrap();
    let mut demo = args(1, 4).demo("weaverd".into(), dir.clone()).unwrap();
    // Fails at loading the world, before any daemon starts.
    demo.reach_dir = dir.join("no-such-world");
    assert!(run(&demo).is_err());
    assert!(
        !stale.exists(),
        "the earlier run's outcomes are still there"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// One episode has no spread to estimate a standard error from: "n/a", not "0.00 SE".
#[test]
fn a_one_episode_run_prints_no_standard_error() {
    let demo = args(1, 4).demo("weaverd".into(), "out".into()).unwrap();
    let settings = RunSettings {
        alignment: "training".into(),
        time_scale: 4,
        deadline_s: 60.0,
        model_sha256: String::new(),
        adapter_sha256: String::new(),
        weaverd_git_sha: "unknown".into(),
    };
    let ep = Episode::new(1000);
    let record = |p| EpisodeRecord::of(p, 1, &ep, Vec::new(), &settings, &passed());
    let mut r = report(Some(0), 0, 0);
    r.planned = vec![record("planned")];
    r.base = vec![record("base")];
    let text = render(&demo, &r);
    assert!(text.contains("+0.0 points, standard error n/a\n"), "{text}");
    assert!(!text.contains(" SE"), "{text}");
    assert_eq!(
        paired_difference(&[true, true], &[false, false]),
        (1.0, None)
    );
}
