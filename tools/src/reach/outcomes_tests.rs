//! Tests of pooling outcome files and of the comparison's statistics (outcomes.rs).

use super::*;

fn write(dir: &Path, name: &str, lines: &[(&str, u64, bool)]) -> PathBuf {
    let path = dir.join(name);
    let text: String = lines
        .iter()
        .map(|(p, s, r)| {
            format!(
                "{{\"policy\":\"{p}\",\"seed\":{s},\"reached\":{r},\"decisions\":3,\
                 \"run_valid\":true}}\n"
            )
        })
        .collect();
    std::fs::write(&path, text).unwrap();
    path
}

fn settings(alignment: &str, time_scale: u64) -> RunSettings {
    RunSettings {
        alignment: alignment.into(),
        time_scale,
        deadline_s: 60.0,
        model_sha256: "ab".into(),
        adapter_sha256: "cd".into(),
        weaverd_git_sha: "0123".into(),
    }
}

/// Lines of a run with `settings` (every line carries them).
fn write_run(dir: &Path, name: &str, seeds: &[u64], settings: &RunSettings) -> PathBuf {
    let path = dir.join(name);
    let s = serde_json::to_string(settings).unwrap();
    let text: String = seeds
        .iter()
        .flat_map(|seed| {
            ["planned", "base"].map(|p| {
                format!("{{\"policy\":\"{p}\",\"seed\":{seed},\"reached\":true,\"settings\":{s},\"run_valid\":true}}\n")
            })
        })
        .collect();
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn runs_of_different_settings_do_not_pool() {
    let d = dir("mixed");
    let training = write_run(&d, "t.jsonl", &[1, 2], &settings("training", 4));
    let same = write_run(&d, "t2.jsonl", &[3], &settings("training", 4));
    assert_eq!(pool(&[&training, &same]).unwrap().episodes, 3);
    let reference = write_run(&d, "r.jsonl", &[3], &settings("reference", 4));
    assert_eq!(
        pool(&[&training, &reference]),
        Err(PoolError::Mixed {
            path: reference.clone(),
            line: 1,
            field: "alignment",
            first: "training".into(),
            found: "reference".into()
        })
    );
    let real_clock = write_run(&d, "x1.jsonl", &[3], &settings("training", 1));
    let e = pool(&[&training, &real_clock]).unwrap_err();
    assert!(
        matches!(&e, PoolError::Mixed { field: "time_scale", first, found, .. } if first == "4" && found == "1"),
        "{e:?}"
    );
    assert!(e.to_string().contains("time_scale 1"), "{e}");
    let mut other_build = settings("training", 4);
    other_build.weaverd_git_sha = "4567".into();
    let built = write_run(&d, "b.jsonl", &[3], &other_build);
    assert!(matches!(
        pool(&[&training, &built]),
        Err(PoolError::Mixed {
            field: "weaverd_git_sha",
            ..
        })
    ));
    // A run from before the settings were recorded does not pool with one that has them.
    let old = write(&d, "old.jsonl", &[("planned", 3, true), ("base", 3, true)]);
    assert!(matches!(
        pool(&[&training, &old]),
        Err(PoolError::Mixed {
            field: "settings",
            ..
        })
    ));
    let _ = std::fs::remove_dir_all(&d);
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reach-pool-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn two_runs_pool_into_one_paired_comparison_by_seed() {
    let d = dir("ok");
    // Seeds 1..=4: planned 1 1 0 1, base 0 1 0 0, split over two files, base lines first.
    let a = write(
        &d,
        "a.jsonl",
        &[
            ("base", 1, false),
            ("base", 2, true),
            ("planned", 1, true),
            ("planned", 2, true),
        ],
    );
    let b = write(
        &d,
        "b.jsonl",
        &[
            ("planned", 4, true),
            ("base", 3, false),
            ("base", 4, false),
            ("planned", 3, false),
        ],
    );
    let p = pool(&[&a, &b]).unwrap();
    assert_eq!((p.episodes, p.planned_reached, p.base_reached), (4, 3, 1));
    // Differences 1 0 0 1: mean 0.5, sample variance 1/3, SE √(1/12).
    assert!((p.difference - 0.5).abs() < 1e-12);
    assert!((p.standard_error.unwrap() - (1.0f64 / 12.0).sqrt()).abs() < 1e-12);
    let text = render(&p, 2);
    assert!(
        text.contains("+50.00 points, standard error 28.87 points, 1.73 SE"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn overlapping_cut_short_or_foreign_files_are_refused() {
    let d = dir("bad");
    let a = write(&d, "a.jsonl", &[("planned", 1, true), ("base", 1, false)]);
    assert_eq!(
        pool(&[&a, &a]),
        Err(PoolError::Duplicate {
            policy: "planned",
            seed: 1
        })
    );
    let cut = write(&d, "cut.jsonl", &[("planned", 2, true)]);
    assert_eq!(
        pool(&[&a, &cut]),
        Err(PoolError::Unpaired {
            seed: 2,
            missing: "base"
        })
    );
    let other = write(&d, "other.jsonl", &[("oracle", 3, true)]);
    assert!(matches!(
        pool(&[&other]),
        Err(PoolError::UnknownPolicy { line: 1, .. })
    ));
    let junk = d.join("junk.jsonl");
    std::fs::write(&junk, "{\"policy\":\"base\",\"seed\":1}\n\nnot json\n").unwrap();
    assert!(matches!(
        pool(&[&junk]),
        Err(PoolError::Malformed { line: 1, .. })
    ));
    let empty = d.join("empty.jsonl");
    std::fs::write(&empty, "\n").unwrap();
    assert_eq!(pool(&[&empty]), Err(PoolError::Empty));
    assert!(matches!(
        pool(&[d.join("missing.jsonl")]),
        Err(PoolError::Read { .. })
    ));
    let _ = std::fs::remove_dir_all(&d);
}

// One pair has no spread to estimate: the old render divided by f64::MIN_POSITIVE and
// printed "4.49e307 SE".
#[test]
fn a_one_episode_pool_has_no_standard_error() {
    let d = dir("one");
    let a = write(&d, "a.jsonl", &[("planned", 1, true), ("base", 1, false)]);
    let p = pool(&[&a]).unwrap();
    assert_eq!((p.episodes, p.standard_error), (1, None));
    let text = render(&p, 1);
    assert!(
        text.contains("+100.00 points, standard error n/a"),
        "{text}"
    );
    assert!(!text.contains("e30") && !text.contains(" SE"), "{text}");
    let _ = std::fs::remove_dir_all(&d);
}

// A failed run's outcomes are no longer both policies' own, and a file from before runs
// were checked may be one: neither pools.
#[test]
fn lines_of_a_failed_or_unchecked_run_do_not_pool() {
    let d = dir("invalid");
    let good = write(
        &d,
        "good.jsonl",
        &[("planned", 1, true), ("base", 1, false)],
    );
    let check = RunCheck {
        daemon_exit: Some(0),
        fallbacks: 2,
        ..RunCheck::default()
    };
    let failed = d.join("failed.jsonl");
    let c = serde_json::to_string(&check).unwrap();
    std::fs::write(
        &failed,
        format!(
            "{{\"policy\":\"planned\",\"seed\":2,\"reached\":true,\"run_valid\":false,\
             \"run_check\":{c}}}\n"
        ),
    )
    .unwrap();
    let e = pool(&[&good, &failed]).unwrap_err();
    assert_eq!(
        e,
        PoolError::InvalidRun {
            path: failed.clone(),
            line: 1,
            why: "weaverd exit Some(0), fallbacks 2, late 0, base unplannable 0".into()
        }
    );
    assert!(e.to_string().contains("failed.jsonl:1"), "{e}");
    let old = d.join("old.jsonl");
    std::fs::write(
        &old,
        "{\"policy\":\"planned\",\"seed\":3,\"reached\":true}\n",
    )
    .unwrap();
    let e = pool(&[&good, &old]).unwrap_err();
    assert_eq!(
        e,
        PoolError::Unchecked {
            path: old.clone(),
            line: 1
        }
    );
    assert!(e.to_string().contains("old.jsonl:1: no run_valid"), "{e}");
    // Taken when the caller accepts unchecked lines (the old file's settings then differ from
    // the checked run's, a refusal of its own, so it pools alone); a failed run never is.
    let old_pair = d.join("old_pair.jsonl");
    std::fs::write(
        &old_pair,
        "{\"policy\":\"planned\",\"seed\":3,\"reached\":true}\n\
         {\"policy\":\"base\",\"seed\":3,\"reached\":false}\n",
    )
    .unwrap();
    assert!(matches!(
        pool(&[&old_pair]),
        Err(PoolError::Unchecked { .. })
    ));
    assert_eq!(pool_with(&[&old_pair], true).unwrap().episodes, 1);
    assert!(matches!(
        pool_with(&[&good, &failed], true),
        Err(PoolError::InvalidRun { .. })
    ));
    let _ = std::fs::remove_dir_all(&d);
}
