//! Pooling the `outcomes.jsonl` files of several reach runs into one paired comparison: a test
//! split across processes (one per core) has its verdict over all of their episodes, paired by
//! seed, not per run.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// What a run's outcomes depend on besides the seeds, written into every line of its
/// `outcomes.jsonl` (`"settings"`): runs that differ in any of them compare different planners
/// (or arms) and do not pool.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunSettings {
    /// `[planner] action_alignment`.
    pub alignment: String,
    /// The simulated arm's clock (`--time-scale`).
    pub time_scale: u64,
    /// Deadline per batch [s].
    pub deadline_s: f64,
    /// SHA-256 of the model weights (`model/model.safetensors`) and of the adapter weights.
    pub model_sha256: String,
    pub adapter_sha256: String,
    /// The commit weaverd was built from (its log's `weaver.context` `git_sha`; `unknown`
    /// when the log does not say).
    pub weaverd_git_sha: String,
}

impl RunSettings {
    /// The first setting in which `other` differs: (name, this value, other value).
    pub fn difference(&self, other: &Self) -> Option<(&'static str, String, String)> {
        let fields = [
            ("alignment", self.alignment.clone(), other.alignment.clone()),
            (
                "time_scale",
                self.time_scale.to_string(),
                other.time_scale.to_string(),
            ),
            (
                "deadline_s",
                self.deadline_s.to_string(),
                other.deadline_s.to_string(),
            ),
            (
                "model_sha256",
                self.model_sha256.clone(),
                other.model_sha256.clone(),
            ),
            (
                "adapter_sha256",
                self.adapter_sha256.clone(),
                other.adapter_sha256.clone(),
            ),
            (
                "weaverd_git_sha",
                self.weaverd_git_sha.clone(),
                other.weaverd_git_sha.clone(),
            ),
        ];
        fields.into_iter().find(|(_, a, b)| a != b)
    }
}

/// What decides whether a run is a valid comparison ([`Self::verdict`]), written into every
/// line of its `outcomes.jsonl` (`"run_check"`, beside its `"run_valid"`): `--pool` refuses
/// the lines of a failed run, whose outcomes are no longer both policies' own.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct RunCheck {
    /// weaverd's exit status (`None`: it did not exit in time).
    pub daemon_exit: Option<i32>,
    /// Planned decisions that were fallbacks, or received after their deadline.
    pub fallbacks: u64,
    pub late: u64,
    /// Base decisions whose trajectory could not be planned, executed as a hold.
    pub base_unplannable: u64,
}

impl RunCheck {
    /// `Ok` if the run compares the two policies: the daemon exited cleanly and neither side
    /// executed anything but its policy's choice, on time. Otherwise what went wrong.
    pub fn verdict(&self) -> Result<(), String> {
        if self.daemon_exit == Some(0)
            && self.fallbacks == 0
            && self.late == 0
            && self.base_unplannable == 0
        {
            return Ok(());
        }
        Err(format!(
            "weaverd exit {:?}, fallbacks {}, late {}, base unplannable {}",
            self.daemon_exit, self.fallbacks, self.late, self.base_unplannable
        ))
    }
}

/// Success rate with its normal-approximation 95 % half-width.
pub fn rate_with_interval(hits: usize, n: usize) -> (f64, f64) {
    let p = hits as f64 / n.max(1) as f64;
    (p, 1.96 * (p * (1.0 - p) / n.max(1) as f64).sqrt())
}

/// Paired difference (planned − base) over the same seeds and its standard error: `None` for
/// fewer than two pairs (no spread to estimate) or differences that are all equal (an estimate
/// of 0 would make any difference infinitely many standard errors).
pub fn paired_difference(planned: &[bool], base: &[bool]) -> (f64, Option<f64>) {
    let d: Vec<f64> = planned
        .iter()
        .zip(base)
        .map(|(a, b)| *a as u8 as f64 - *b as u8 as f64)
        .collect();
    let n = d.len().max(1) as f64;
    let mean = d.iter().sum::<f64>() / n;
    if d.len() < 2 {
        return (mean, None);
    }
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var > 0.0).then(|| (var / n).sqrt()))
}

/// "standard error S points, Z SE" of a paired `difference` (fractions; points with
/// `decimals`), "standard error n/a" without one.
pub fn standard_error_text(
    difference: f64,
    standard_error: Option<f64>,
    decimals: usize,
) -> String {
    match standard_error {
        Some(se) => format!(
            "standard error {:.*} points, {:.2} SE",
            decimals,
            100.0 * se,
            difference / se
        ),
        None => "standard error n/a".into(),
    }
}

/// SHA-256 of the file at `path`, in hex.
pub fn file_sha256(path: &Path) -> Result<String, String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// The fields of an `outcomes.jsonl` line the comparison needs (the rest is ignored).
#[derive(Deserialize)]
struct OutcomeLine {
    policy: String,
    seed: u64,
    reached: bool,
    /// Absent in the lines of runs before the settings were recorded.
    settings: Option<RunSettings>,
    /// Absent in the lines of runs before validity was recorded (a failed run's among them).
    run_valid: Option<bool>,
    run_check: Option<RunCheck>,
}

/// Both policies over the pooled seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct PooledOutcomes {
    /// Seeds with both a planned and a base episode.
    pub episodes: usize,
    pub base_reached: usize,
    pub planned_reached: usize,
    /// Paired difference planned − base [fraction of episodes] and its standard error (`None`
    /// for fewer than two seeds or differences that are all equal).
    pub difference: f64,
    pub standard_error: Option<f64>,
}

/// Why the files cannot be pooled.
#[derive(Debug, Clone, PartialEq)]
pub enum PoolError {
    Read {
        path: PathBuf,
        reason: String,
    },
    Malformed {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    UnknownPolicy {
        path: PathBuf,
        line: usize,
        policy: String,
    },
    /// A line of a run that failed its check (`run_valid` false): `why` says how.
    InvalidRun {
        path: PathBuf,
        line: usize,
        why: String,
    },
    /// A line without `run_valid`: written before runs were checked, so possibly a failed
    /// run's.
    Unchecked {
        path: PathBuf,
        line: usize,
    },
    /// The same seed twice for one policy (a file given twice, or overlapping runs).
    Duplicate {
        policy: &'static str,
        seed: u64,
    },
    /// A seed with only one of the two policies (a run cut short).
    Unpaired {
        seed: u64,
        missing: &'static str,
    },
    /// A line whose run settings differ from the first line's (another alignment, arm clock,
    /// model, adapter, deadline or weaverd build; `field` "settings": recorded in one, not in
    /// the other).
    Mixed {
        path: PathBuf,
        line: usize,
        field: &'static str,
        first: String,
        found: String,
    },
    Empty,
}

impl fmt::Display for PoolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Read { path, reason } => write!(f, "{}: {reason}", path.display()),
            Self::Malformed { path, line, reason } => {
                write!(
                    f,
                    "{}:{line}: not an outcome line: {reason}",
                    path.display()
                )
            }
            Self::UnknownPolicy { path, line, policy } => write!(
                f,
                "{}:{line}: policy {policy:?}, expected \"planned\" or \"base\"",
                path.display()
            ),
            Self::InvalidRun { path, line, why } => write!(
                f,
                "{}:{line}: from a run that failed its check ({why}): not a valid comparison, \
                 refused",
                path.display()
            ),
            Self::Unchecked { path, line } => write!(
                f,
                "{}:{line}: no run_valid: written before runs were checked, it may be a failed \
                 run's; rerun those seeds to pool them",
                path.display()
            ),
            Self::Duplicate { policy, seed } => {
                write!(f, "seed {seed} appears twice for the {policy} policy")
            }
            Self::Unpaired { seed, missing } => {
                write!(f, "seed {seed} has no {missing} episode")
            }
            Self::Mixed {
                path,
                line,
                field,
                first,
                found,
            } => write!(
                f,
                "{}:{line}: {field} {found}, but the first line pooled has {first}: runs of different settings do not pool",
                path.display()
            ),
            Self::Empty => write!(f, "no episodes"),
        }
    }
}

/// Reads every file and pairs the two policies' episodes by seed; a line without the run's
/// validity (written before outcome files recorded it) is refused.
pub fn pool(paths: &[impl AsRef<Path>]) -> Result<PooledOutcomes, PoolError> {
    pool_with(paths, false)
}

/// [`pool`], taking lines that do not record the run's validity when `accept_unchecked` (the
/// caller says so: their runs were judged, if at all, by whoever kept the files); a line of a
/// run recorded as failed is refused always.
pub fn pool_with(
    paths: &[impl AsRef<Path>],
    accept_unchecked: bool,
) -> Result<PooledOutcomes, PoolError> {
    // seed → (planned, base)
    let mut by_seed: BTreeMap<u64, (Option<bool>, Option<bool>)> = BTreeMap::new();
    // The first line's settings, which every other line must have.
    let mut first: Option<Option<RunSettings>> = None;
    for path in paths {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| PoolError::Read {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        for (i, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let o: OutcomeLine = serde_json::from_str(line).map_err(|e| PoolError::Malformed {
                path: path.to_path_buf(),
                line: i + 1,
                reason: e.to_string(),
            })?;
            match o.run_valid {
                Some(true) => {}
                Some(false) => {
                    return Err(PoolError::InvalidRun {
                        path: path.to_path_buf(),
                        line: i + 1,
                        why: o.run_check.map_or_else(
                            || "no run_check".into(),
                            |c| {
                                c.verdict()
                                    .err()
                                    .unwrap_or_else(|| "run_check passes".into())
                            },
                        ),
                    })
                }
                None if accept_unchecked => {}
                None => {
                    return Err(PoolError::Unchecked {
                        path: path.to_path_buf(),
                        line: i + 1,
                    })
                }
            }
            let mixed = |field, first: String, found: String| PoolError::Mixed {
                path: path.to_path_buf(),
                line: i + 1,
                field,
                first,
                found,
            };
            let recorded = |s: &Option<RunSettings>| {
                if s.is_some() {
                    "recorded"
                } else {
                    "not recorded"
                }
                .to_string()
            };
            match (first.get_or_insert_with(|| o.settings.clone()), &o.settings) {
                (Some(a), Some(b)) => {
                    if let Some((field, x, y)) = a.difference(b) {
                        return Err(mixed(field, x, y));
                    }
                }
                (None, None) => {}
                (a, b) => {
                    let a = recorded(a);
                    return Err(mixed("settings", a, recorded(b)));
                }
            }
            let entry = by_seed.entry(o.seed).or_default();
            let (slot, policy) = match o.policy.as_str() {
                "planned" => (&mut entry.0, "planned"),
                "base" => (&mut entry.1, "base"),
                _ => {
                    return Err(PoolError::UnknownPolicy {
                        path: path.to_path_buf(),
                        line: i + 1,
                        policy: o.policy,
                    })
                }
            };
            if slot.replace(o.reached).is_some() {
                return Err(PoolError::Duplicate {
                    policy,
                    seed: o.seed,
                });
            }
        }
    }
    let (mut planned, mut base) = (Vec::new(), Vec::new());
    for (seed, pair) in by_seed {
        match pair {
            (Some(p), Some(b)) => {
                planned.push(p);
                base.push(b);
            }
            (None, _) => {
                return Err(PoolError::Unpaired {
                    seed,
                    missing: "planned",
                })
            }
            (_, None) => {
                return Err(PoolError::Unpaired {
                    seed,
                    missing: "base",
                })
            }
        }
    }
    if planned.is_empty() {
        return Err(PoolError::Empty);
    }
    let (difference, standard_error) = paired_difference(&planned, &base);
    Ok(PooledOutcomes {
        episodes: planned.len(),
        base_reached: base.iter().filter(|r| **r).count(),
        planned_reached: planned.iter().filter(|r| **r).count(),
        difference,
        standard_error,
    })
}

/// The pooled comparison as the demo prints a single run's.
pub fn render(p: &PooledOutcomes, files: usize) -> String {
    let n = p.episodes;
    let (bp, bi) = rate_with_interval(p.base_reached, n);
    let (pp, pi) = rate_with_interval(p.planned_reached, n);
    format!(
        "reach world, {n} episodes pooled from {files} outcome files, paired by seed\n\
         | policy | reached | success (95 % interval) |\n\
         |---|---|---|\n\
         | base policy (candidate 0) | {}/{n} | {:.1} % (±{:.1}) |\n\
         | weaverd planning over iceoryx2 | {}/{n} | {:.1} % (±{:.1}) |\n\
         difference planned − base (paired): {:+.2} points, {}",
        p.base_reached,
        100.0 * bp,
        100.0 * bi,
        p.planned_reached,
        100.0 * pp,
        100.0 * pi,
        100.0 * p.difference,
        standard_error_text(p.difference, p.standard_error, 2),
    )
}

#[cfg(test)]
#[path = "outcomes_tests.rs"]
mod tests;
