//! What the compute may run on: how many pool threads `runtime.worker_threads = 0` means, and
//! whether the CPU backend's matrix products run allocation-free on this CPU.

use weaver_model::gemm::GemmCpu;

use crate::app::StartError;
use crate::config::RuntimeSection;

/// Distinct CPUs in `runtime.compute_cpus` (a CPU listed twice is one core).
pub fn distinct_compute_cpus(runtime: &RuntimeSection) -> usize {
    let mut cpus = runtime.compute_cpus.clone();
    cpus.sort_unstable();
    cpus.dedup();
    cpus.len()
}

/// Threads of the model's pool: `worker_threads`, or for 0 one per CPU the compute thread will
/// be pinned to (`compute_cpus`), else one per CPU the process may run on. The pool inherits
/// the compute thread's pin, so more threads than those CPUs only take turns on them, and a
/// thread descheduled while it holds a task makes the others spin for it.
pub fn pool_threads(runtime: &RuntimeSection) -> usize {
    match (runtime.worker_threads, distinct_compute_cpus(runtime)) {
        (0, 0) => weaver_model::workspace::resolve_threads(0),
        (0, cpus) => cpus.min(weaver_model::workspace::MAX_THREADS),
        (threads, _) => threads,
    }
}

/// The CPU backend needs faer's allocation-free kernels (x86-64 with AVX2+FMA or AVX-512):
/// elsewhere every product allocates on the compute threads, and decisions differ in their
/// low bits from those hosts, so a log does not replay exactly across them. Refused unless
/// `runtime.allow_allocating_gemm` is set, which only warns.
pub fn check_gemm_cpu(runtime: &RuntimeSection, cpu: GemmCpu) -> Result<(), StartError> {
    match cpu.check() {
        Ok(()) => Ok(()),
        Err(e) if runtime.allow_allocating_gemm => {
            tracing::warn!(
                "{e}: running anyway (runtime.allow_allocating_gemm): matrix products allocate on every call and decisions do not replay bit for bit on AVX2+FMA hosts"
            );
            Ok(())
        }
        Err(e) => Err(StartError::AllocatingGemm(e)),
    }
}
