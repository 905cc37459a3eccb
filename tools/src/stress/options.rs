//! The numeric options of a stress run, checked before anything starts.

use std::time::Duration;

/// Longest `--seconds` [s]: a scenario's simulators run up to 600 s longer (client-restart's
/// first one), well within [`crate::sim::MAX_SECONDS`].
pub const MAX_SECONDS: f64 = 1e6;
/// Longest `--startup-timeout-s` [s]: a day.
pub const MAX_STARTUP_TIMEOUT_S: f64 = 86_400.0;

/// Checks the numeric options of a run (each error names its option); `Ok`: the startup
/// timeout, at least 1 s. Out of range, they would overflow the run's clocks or hand the
/// simulator settings it refuses.
pub fn check_options(
    seconds: f64,
    candidates: usize,
    deadline_ms: f64,
    margin_ms: Option<f64>,
    startup_timeout_s: f64,
) -> Result<Duration, String> {
    use crate::sim::check_positive;
    check_positive("--seconds", seconds, MAX_SECONDS)?;
    let max_candidates = shm_types::limits::MAX_CANDIDATES;
    if !(1..=max_candidates).contains(&candidates) {
        return Err(format!(
            "--candidates {candidates}: expected 1 to {max_candidates}"
        ));
    }
    check_positive("--deadline-ms", deadline_ms, crate::sim::MAX_DEADLINE_MS)?;
    if let Some(m) = margin_ms.filter(|m| !(m.is_finite() && *m >= 0.0)) {
        return Err(format!("--margin-ms {m}: expected a number ≥ 0"));
    }
    check_positive(
        "--startup-timeout-s",
        startup_timeout_s,
        MAX_STARTUP_TIMEOUT_S,
    )?;
    Duration::try_from_secs_f64(startup_timeout_s.max(1.0))
        .map_err(|e| format!("--startup-timeout-s {startup_timeout_s}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_that_would_overflow_a_clock_or_mean_nothing_are_refused() {
        assert_eq!(
            check_options(3.0, 2, 600.0, Some(40.0), 120.0),
            Ok(Duration::from_secs(120))
        );
        let refused = |r: Result<Duration, String>, option: &str| {
            let err = r.unwrap_err();
            assert!(err.starts_with(option), "{err}");
        };
        refused(
            check_options(3.0, 2, 600.0, None, f64::INFINITY),
            "--startup-timeout-s inf",
        );
        refused(
            check_options(3.0, 2, 600.0, None, f64::NAN),
            "--startup-timeout-s NaN",
        );
        refused(check_options(1e300, 2, 600.0, None, 120.0), "--seconds");
        refused(check_options(0.0, 2, 600.0, None, 120.0), "--seconds 0");
        refused(check_options(3.0, 0, 600.0, None, 120.0), "--candidates 0");
        refused(check_options(3.0, 2, 0.0, None, 120.0), "--deadline-ms 0");
        refused(check_options(3.0, 2, -1.0, None, 120.0), "--deadline-ms -1");
        refused(
            check_options(3.0, 2, f64::NAN, None, 120.0),
            "--deadline-ms NaN",
        );
        refused(
            check_options(3.0, 2, 600.0, Some(f64::NAN), 120.0),
            "--margin-ms NaN",
        );
    }
}
