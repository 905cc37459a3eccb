//! The port against the reference fixtures: forward pass, cached and uncached rollouts, heads,
//! advantages and the chosen candidate, within the README's tolerances.

use std::path::PathBuf;

use weaver_model::golden::run_golden;

/// Tensor names and element counts of a safetensors file, read here with the `safetensors` crate
/// (not the checker's reader).
fn keys_of(path: &std::path::Path) -> Vec<(String, usize)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut keys: Vec<(String, usize)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.shape().iter().product()))
        .collect();
    keys.sort();
    keys
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/fixtures")
        .join(name)
}

fn check(name: &str) {
    let report = run_golden(&fixture(name), 1).unwrap();
    // Every expected tensor was compared in full, or consumed as an input; nothing skipped.
    let expected = keys_of(&fixture(name).join("expected.safetensors"));
    let mut seen: Vec<(String, usize)> = report
        .comparisons
        .iter()
        .map(|c| (c.name.clone(), c.values))
        .collect();
    for used in &report.used_as_inputs {
        let n = expected.iter().find(|(k, _)| k == used).map_or(0, |e| e.1);
        seen.push((used.clone(), n));
    }
    seen.sort();
    assert_eq!(seen, expected, "{name}: compared tensors");
    assert_eq!(report.used_as_inputs, ["forward.tau", "best"]);
    assert_eq!(
        report.comparisons.len(),
        12,
        "{name}: 3 groups × (2 views + states) + 3 heads"
    );
    for c in &report.comparisons {
        println!("{name} {:32} {:.3e} (tol {:.0e})", c.name, c.max_abs, c.tol);
    }
    println!(
        "{name} best {} expected {}; cached vs uncached {:.3e}",
        report.best, report.expected_best, report.cached_vs_uncached
    );
    for c in &report.comparisons {
        assert!(
            c.ok(),
            "{name}: {} max abs error {} > {}",
            c.name,
            c.max_abs,
            c.tol
        );
    }
    assert_eq!(report.best, report.expected_best, "{name}: best candidate");
    assert!(
        report.cached_vs_uncached <= 1e-5,
        "{name}: cached vs uncached {}",
        report.cached_vs_uncached
    );
}

#[test]
fn steer_fixture_matches_the_reference_within_tolerance() {
    check("weaver-tiny-steer");
}

#[test]
fn pyramid_fixture_matches_the_reference_within_tolerance() {
    check("weaver-tiny-pyramid");
}

/// A copy of a fixture folder (symlinks) whose `expected.safetensors` is rewritten by `edit`.
fn fixture_with_expected(
    name: &str,
    label: &str,
    edit: impl FnOnce(&mut Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>),
) -> PathBuf {
    let src = fixture(name);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("golden-{label}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["config.yaml", "model.safetensors", "inputs.safetensors"] {
        std::os::unix::fs::symlink(src.join(f).canonicalize().unwrap(), dir.join(f)).unwrap();
    }
    let bytes = std::fs::read(src.join("expected.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    edit(&mut owned);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, dtype, shape, data)| {
            let v = safetensors::tensor::TensorView::new(*dtype, shape.clone(), data).unwrap();
            (n.clone(), v)
        })
        .collect();
    std::fs::write(
        dir.join("expected.safetensors"),
        safetensors::tensor::serialize(views, None).unwrap(),
    )
    .unwrap();
    dir
}

/// A missing expected tensor is an error, not a skipped comparison.
#[test]
fn a_missing_expected_tensor_fails_the_check() {
    for missing in [
        "forward.tau",
        "forward.states",
        "rollout.wrist_left",
        "values",
    ] {
        let dir = fixture_with_expected("weaver-tiny-steer", missing, |t| {
            t.retain(|(n, _, _, _)| n != missing)
        });
        let result = run_golden(&dir, 1);
        let _ = std::fs::remove_dir_all(&dir);
        let err = result
            .err()
            .unwrap_or_else(|| panic!("{missing} removed and the check ran"));
        assert!(err.contains(missing), "{missing}: {err}");
    }
}

/// An expected tensor the checker does not know is an error, not silently ignored.
#[test]
fn an_uncompared_expected_tensor_fails_the_check() {
    let dir = fixture_with_expected("weaver-tiny-steer", "extra", |t| {
        t.push((
            "rollout.extra_view".into(),
            safetensors::Dtype::F32,
            vec![1],
            1.0f32.to_le_bytes().to_vec(),
        ))
    });
    let result = run_golden(&dir, 1);
    let _ = std::fs::remove_dir_all(&dir);
    let err = result.expect_err("an extra expected tensor passed");
    assert!(err.contains("rollout.extra_view"), "{err}");
}
