//! How many pool threads the compute gets: `worker_threads = 0` counts the CPUs the compute
//! thread is pinned to, and more threads than those CPUs is a config error (review-rt
//! finding 3: with the shipped affinity, 0 gave 3 threads on 2 compute CPUs).

use daemon::config::{ConfigError, DaemonConfig, RuntimeSection};
use daemon::cpus::pool_threads;

fn runtime(worker_threads: usize, compute_cpus: &[usize]) -> RuntimeSection {
    RuntimeSection {
        worker_threads,
        compute_cpus: compute_cpus.to_vec(),
        ..Default::default()
    }
}

fn tiny_config() -> DaemonConfig {
    DaemonConfig::from_file(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets/weaverd-tiny.toml"),
    )
    .unwrap()
}

#[test]
fn zero_threads_counts_the_compute_cpus() {
    assert_eq!(pool_threads(&runtime(0, &[0])), 1);
    assert_eq!(pool_threads(&runtime(0, &[2, 3])), 2);
    // A CPU listed twice is one core.
    assert_eq!(pool_threads(&runtime(0, &[3, 2, 3])), 2);
    // An explicit count is kept.
    assert_eq!(pool_threads(&runtime(1, &[2, 3])), 1);
    // Without compute_cpus: the CPUs of the process's affinity, at least one.
    assert_eq!(
        pool_threads(&runtime(0, &[])),
        weaver_model::workspace::affinity_cpus()
    );
}

#[test]
fn more_threads_than_compute_cpus_are_refused_by_the_check() {
    let mut c = tiny_config();
    c.runtime.compute_cpus = vec![0, 1];
    c.runtime.worker_threads = 2;
    c.check().unwrap();
    c.runtime.worker_threads = 3;
    match c.check() {
        Err(ConfigError::ThreadsExceedComputeCpus {
            worker_threads: 3,
            compute_cpus: 2,
        }) => {}
        other => panic!("{other:?}"),
    }
    // No compute_cpus: no bound beyond the range check.
    c.runtime.compute_cpus.clear();
    c.check().unwrap();
}
