//! The port against the reference fixtures: forward pass, cached and uncached rollouts, heads,
//! advantages and the chosen candidate, within the README's tolerances.

use std::path::PathBuf;

use daemon::model::golden::run_golden;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/fixtures")
        .join(name)
}

fn check(name: &str) {
    let report = run_golden(&fixture(name), 1).unwrap();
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
