//! What the compute needs of its CPUs. How many pool threads it gets: `worker_threads = 0`
//! counts the CPUs the compute thread is pinned to, and more threads than those CPUs is a
//! config error (review-rt finding 3: with the shipped affinity, 0 gave 3 threads on 2 compute
//! CPUs). And the CPU backend refuses a CPU where faer's products allocate on every call
//! (review-rt finding 2).

use daemon::app::StartError;
use daemon::config::{ConfigError, DaemonConfig, RuntimeSection};
use daemon::cpus::{check_gemm_cpu, pool_threads};
use weaver_model::gemm::{AllocatingGemm, GemmCpu};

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

const AVX2_FMA: GemmCpu = GemmCpu {
    x86_64: true,
    avx512f: false,
    avx2: true,
    fma: true,
};

#[test]
fn load_refuses_a_cpu_without_avx2_fma() {
    let strict = RuntimeSection::default();
    assert!(!strict.allow_allocating_gemm, "refused unless opted in");
    let no_avx2_fma = GemmCpu {
        avx2: false,
        fma: false,
        ..AVX2_FMA
    };
    match check_gemm_cpu(&strict, no_avx2_fma) {
        Err(StartError::AllocatingGemm(AllocatingGemm::MissingFeatures { missing })) => {
            assert_eq!(missing, "avx2 and fma")
        }
        other => panic!("{other:?}"),
    }
    // AVX2 without FMA (some VM CPU models) takes the same fallback.
    let no_fma = GemmCpu {
        fma: false,
        ..AVX2_FMA
    };
    let e = check_gemm_cpu(&strict, no_fma).unwrap_err().to_string();
    assert!(e.contains("lacks fma"), "{e}");
    assert!(e.contains("allow_allocating_gemm"), "{e}");
    // Off x86-64 there are no allocation-free kernels at all.
    let other_arch = GemmCpu {
        x86_64: false,
        ..AVX2_FMA
    };
    assert!(matches!(
        check_gemm_cpu(&strict, other_arch),
        Err(StartError::AllocatingGemm(AllocatingGemm::NotX86 { .. }))
    ));
    // What faer runs its own kernels on.
    check_gemm_cpu(&strict, AVX2_FMA).unwrap();
    let avx512 = GemmCpu {
        avx512f: true,
        avx2: false,
        fma: false,
        ..AVX2_FMA
    };
    check_gemm_cpu(&strict, avx512).unwrap();
    // The opt-in runs anyway.
    let opted_in = RuntimeSection {
        allow_allocating_gemm: true,
        ..Default::default()
    };
    check_gemm_cpu(&opted_in, no_avx2_fma).unwrap();
    check_gemm_cpu(&opted_in, other_arch).unwrap();
}

#[test]
fn the_opt_in_parses_and_is_off_by_default() {
    let c = tiny_config();
    assert!(!c.runtime.allow_allocating_gemm);
    let tiny = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets");
    let text = std::fs::read_to_string(tiny.join("weaverd-tiny.toml"))
        .unwrap()
        .replace("[runtime]\n", "[runtime]\nallow_allocating_gemm = true\n");
    assert!(
        text.contains("allow_allocating_gemm = true"),
        "the tiny config has [runtime]"
    );
    let path = std::env::temp_dir().join(format!("weaverd-gemm-{}.toml", std::process::id()));
    std::fs::write(&path, text).unwrap();
    let parsed = DaemonConfig::from_file(&path);
    std::fs::remove_file(&path).unwrap();
    assert!(parsed.unwrap().runtime.allow_allocating_gemm);
}
