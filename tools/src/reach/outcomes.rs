//! Pooling the `outcomes.jsonl` files of several reach runs into one paired comparison: a test
//! split across processes (one per core) has its verdict over all of their episodes, paired by
//! seed, not per run.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::demo::{paired_difference, rate_with_interval};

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
}

/// Both policies over the pooled seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct PooledOutcomes {
    /// Seeds with both a planned and a base episode.
    pub episodes: usize,
    pub base_reached: usize,
    pub planned_reached: usize,
    /// Paired difference planned − base [fraction of episodes] and its standard error.
    pub difference: f64,
    pub standard_error: f64,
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

/// Reads every file and pairs the two policies' episodes by seed.
pub fn pool(paths: &[impl AsRef<Path>]) -> Result<PooledOutcomes, PoolError> {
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
         difference planned − base (paired): {:+.2} points, standard error {:.2} points, {:.2} SE",
        p.base_reached,
        100.0 * bp,
        100.0 * bi,
        p.planned_reached,
        100.0 * pp,
        100.0 * pi,
        100.0 * p.difference,
        100.0 * p.standard_error,
        p.difference / p.standard_error.max(f64::MIN_POSITIVE),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, lines: &[(&str, u64, bool)]) -> PathBuf {
        let path = dir.join(name);
        let text: String = lines
            .iter()
            .map(|(p, s, r)| {
                format!("{{\"policy\":\"{p}\",\"seed\":{s},\"reached\":{r},\"decisions\":3}}\n")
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
                    format!("{{\"policy\":\"{p}\",\"seed\":{seed},\"reached\":true,\"settings\":{s}}}\n")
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
        assert!((p.standard_error - (1.0f64 / 12.0).sqrt()).abs() < 1e-12);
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
}
