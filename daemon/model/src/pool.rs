//! The model's own worker pool: a fixed set of threads that run the tiles of one parallel region.
//!
//! Why not rayon: a rayon scope allocates per task and splits work by thread count. Here a region
//! is `n_tasks` independent tasks whose boundaries the caller fixes from the shapes alone
//! (never from the thread count); whichever thread runs a task computes it the same way, so
//! results are bit-identical at any thread count. A call allocates nothing and takes no lock; a
//! thread out of work watches for the next region for at most [`SPIN_BEFORE_PARK`], then parks
//! (futex). The calling thread works too (worker 0), and it takes every task nobody else has
//! claimed yet, so a worker descheduled by a busy machine delays a region by at most the one
//! task it holds.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::{JoinHandle, Thread};

/// A task body: `(task index, worker index)`; worker indices are `0 .. threads`, unique per
/// running thread, so a worker may use scratch indexed by its worker index.
pub type TaskFn<'a> = dyn Fn(usize, usize) + Sync + 'a;

// The claim word packs (generation: 24 bits, tasks: 20 bits, next task: 20 bits), so a worker
// holding a stale view of an earlier region can never claim a task of the current one.
const IDX_BITS: u32 = 20;
const IDX_MASK: u64 = (1 << IDX_BITS) - 1;
const GEN_MASK: u64 = (1 << 24) - 1;
/// Most tasks one region may have.
pub const MAX_TASKS: usize = IDX_MASK as usize;

fn pack(generation: u64, n: usize, next: usize) -> u64 {
    ((generation & GEN_MASK) << (2 * IDX_BITS)) | ((n as u64) << IDX_BITS) | next as u64
}

fn unpack(word: u64) -> (u64, usize, usize) {
    (
        word >> (2 * IDX_BITS),
        ((word >> IDX_BITS) & IDX_MASK) as usize,
        (word & IDX_MASK) as usize,
    )
}

struct Shared {
    claim: AtomicU64,
    /// Tasks of the current region not yet finished.
    remaining: AtomicUsize,
    /// The current region's body (lifetime erased; valid while `remaining > 0`).
    job: UnsafeCell<Option<*const TaskFn<'static>>>,
    /// The thread waiting for the region to finish.
    caller: UnsafeCell<Option<Thread>>,
    shutdown: AtomicBool,
    /// A task of the current region panicked (set by any thread, read by the caller).
    panicked: AtomicBool,
    /// Per worker: how often it left its wait to look at a region (tests read it).
    wakes: Box<[PaddedCount]>,
}

/// A counter on its own cache line, so workers counting their own wake-ups share none.
#[repr(align(64))]
struct PaddedCount(AtomicU64);

// SAFETY: `job` and `caller` are written only by the caller between regions (when no task is
// claimable and `remaining == 0`), and read by workers only after claiming a task of the current
// region, which the Release store of `claim` orders after those writes.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

/// How long a thread that ran out of work watches for more before it parks. Waking a parked
/// thread costs 30 µs typically and up to ~1 ms on a busy virtual machine (measured), which on
/// a batch-1 region of a few hundred µs is most of the region; regions follow each other within
/// µs. Bounded: a thread never spins longer than this before it sleeps.
pub const SPIN_BEFORE_PARK: std::time::Duration = std::time::Duration::from_micros(50);

impl Shared {
    /// Whether a task of some region is waiting to be claimed by `worker` (or the pool shuts
    /// down). A region of `n` tasks is for workers `0 .. n` only: a wider pool's other workers
    /// neither are woken for it nor re-arm their watch on it, so they park instead of spinning
    /// through a decision of narrow regions.
    fn claimable(&self, worker: usize) -> bool {
        let (_, n, next) = unpack(self.claim.load(Ordering::Acquire));
        (next < n && worker < n) || self.shutdown.load(Ordering::Acquire)
    }

    /// Watches `ready` for at most [`SPIN_BEFORE_PARK`]; whether it became true.
    fn wait_briefly(&self, ready: impl Fn(&Self) -> bool) -> bool {
        let start = std::time::Instant::now();
        loop {
            for _ in 0..64 {
                if ready(self) {
                    return true;
                }
                std::hint::spin_loop();
            }
            if start.elapsed() >= SPIN_BEFORE_PARK {
                return ready(self);
            }
        }
    }

    /// Claims and runs tasks until none is left; returns when nothing is claimable.
    fn work(&self, worker: usize) {
        loop {
            let word = self.claim.load(Ordering::Acquire);
            let (generation, n, next) = unpack(word);
            if next >= n || worker >= n {
                return;
            }
            if self
                .claim
                .compare_exchange_weak(
                    word,
                    pack(generation, n, next + 1),
                    Ordering::AcqRel,
                    Ordering::Acquire,
                )
                .is_err()
            {
                continue;
            }
            // SAFETY: a task of the current region is claimed and unfinished, so the caller is
            // still inside `run` and the body and caller handle it published are alive.
            let (job, caller) = unsafe { (*self.job.get(), (*self.caller.get()).clone()) };
            if let Some(job) = job {
                // A panicking task must still count as finished: otherwise the caller parks
                // forever (a worker's panic) or unwinds out of `run` while workers still use its
                // stack (the caller's panic). The panic is re-raised on the caller once the
                // region is over, where the backend's `catch_unwind` turns it into a fallback.
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe {
                    (*job)(next, worker)
                }));
                if ran.is_err() {
                    self.panicked.store(true, Ordering::Release);
                }
            }
            if self.remaining.fetch_sub(1, Ordering::AcqRel) == 1 {
                if let Some(c) = caller {
                    c.unpark();
                }
            }
        }
    }
}

/// A fixed pool of `threads − 1` workers plus the calling thread.
pub struct WorkerPool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    generation: u64,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "WorkerPool({} threads)", self.threads())
    }
}

/// Model workers never take SIGINT/SIGTERM/SIGHUP: a process-directed stop then reaches a thread of
/// the application, whose handler it is (the daemon holds the signals on its own thread while
/// iceoryx2's capture handler is in place, and a worker taking one then would lose it).
fn hold_stop_signals() {
    #[cfg(unix)]
    // SAFETY: sigset operations on a local set, then pthread_sigmask on the calling thread.
    unsafe {
        let mut set: libc::sigset_t = core::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::sigaddset(&mut set, libc::SIGHUP);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, core::ptr::null_mut());
    }
}

impl WorkerPool {
    /// A pool of `threads` (≥ 1) threads in all; `threads = 1` spawns nothing. Every thread of
    /// the pool, the calling one included, has its GEMM state set up before this returns
    /// ([`prepare_thread`](super::gemm::prepare_thread)).
    pub fn new(threads: usize) -> Self {
        super::gemm::prepare_thread();
        let shared = Arc::new(Shared {
            claim: AtomicU64::new(0),
            remaining: AtomicUsize::new(0),
            job: UnsafeCell::new(None),
            caller: UnsafeCell::new(None),
            shutdown: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
            wakes: (0..threads.max(1))
                .map(|_| PaddedCount(AtomicU64::new(0)))
                .collect(),
        });
        // Start-up only: the caller waits until every worker has prepared its thread.
        let ready = Arc::new(std::sync::Barrier::new(threads.max(1)));
        let workers = (1..threads.max(1))
            .map(|w| {
                let shared = shared.clone();
                let ready = ready.clone();
                std::thread::Builder::new()
                    .name(format!("weaver-worker-{w}"))
                    .spawn(move || {
                        hold_stop_signals();
                        super::gemm::prepare_thread();
                        ready.wait();
                        loop {
                            shared.work(w);
                            if shared.shutdown.load(Ordering::Acquire) {
                                return;
                            }
                            if !shared.wait_briefly(|s| s.claimable(w)) {
                                std::thread::park();
                            }
                            shared.wakes[w].0.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                    .expect("spawning a model worker thread")
            })
            .collect();
        ready.wait();
        Self {
            shared,
            workers,
            generation: 0,
        }
    }

    /// Threads that run a region (workers + the caller).
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `f(task, worker)` for every task in `0 .. n_tasks` and returns when all are done.
    /// Tasks must be independent (each writes only its own outputs).
    pub fn run(&mut self, n_tasks: usize, f: &TaskFn<'_>) {
        assert!(n_tasks <= MAX_TASKS, "{n_tasks} tasks in one region");
        if self.workers.is_empty() || n_tasks <= 1 {
            for t in 0..n_tasks {
                f(t, 0);
            }
            return;
        }
        let s = &*self.shared;
        self.generation = self.generation.wrapping_add(1);
        // SAFETY: the previous region finished (`remaining == 0`, nothing claimable), so no
        // worker reads these cells now; `run` does not return before this region's tasks are
        // done, which keeps `f` alive for as long as a worker can reach it.
        unsafe {
            let erased: *const TaskFn<'static> = std::mem::transmute(f as *const TaskFn<'_>);
            *s.job.get() = Some(erased);
            let me = &mut *s.caller.get();
            if me.as_ref().map(|t| t.id()) != Some(std::thread::current().id()) {
                *me = Some(std::thread::current());
            }
        }
        s.remaining.store(n_tasks, Ordering::Relaxed);
        s.claim
            .store(pack(self.generation, n_tasks, 0), Ordering::Release);
        // Workers 1 .. n_tasks take part (see `claimable`), the caller being worker 0.
        for w in &self.workers[..(n_tasks - 1).min(self.workers.len())] {
            w.thread().unpark();
        }
        s.work(0);
        if !s.wait_briefly(|s| s.remaining.load(Ordering::Acquire) == 0) {
            while s.remaining.load(Ordering::Acquire) != 0 {
                std::thread::park();
            }
        }
        // SAFETY: every task finished; clear the dangling body pointer before `f` dies.
        unsafe { *s.job.get() = None };
        if s.panicked.swap(false, Ordering::AcqRel) {
            panic!("a model worker task panicked (region of {n_tasks} tasks)");
        }
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::Release);
        for w in &self.workers {
            w.thread().unpark();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// A buffer that the tasks of one region write in disjoint parts.
pub struct Disjoint<'a> {
    ptr: *mut f32,
    len: usize,
    _borrow: std::marker::PhantomData<&'a mut [f32]>,
}

// SAFETY: access goes through `part`, whose contract is that concurrent parts do not overlap.
unsafe impl Sync for Disjoint<'_> {}
unsafe impl Send for Disjoint<'_> {}

impl<'a> Disjoint<'a> {
    /// Borrow `buf` for one region.
    pub fn new(buf: &'a mut [f32]) -> Self {
        Self {
            ptr: buf.as_mut_ptr(),
            len: buf.len(),
            _borrow: std::marker::PhantomData,
        }
    }

    /// `buf[start .. start + len]`.
    ///
    /// # Safety
    /// No other live reference (from any task) may overlap this range.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn part(&self, start: usize, len: usize) -> &mut [f32] {
        assert!(
            start + len <= self.len,
            "part {start}+{len} of {}",
            self.len
        );
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }

    /// Row-major `nrows × ncols` view at `start` with row stride `stride` (a column block).
    ///
    /// # Safety
    /// No other live reference (from any task) may overlap the viewed elements.
    pub unsafe fn mat(
        &self,
        start: usize,
        nrows: usize,
        ncols: usize,
        stride: usize,
    ) -> faer::MatMut<'_, f32> {
        if nrows > 0 {
            assert!(
                start + (nrows - 1) * stride + ncols <= self.len,
                "view out of bounds"
            );
        }
        unsafe {
            faer::MatMut::from_raw_parts_mut(self.ptr.add(start), nrows, ncols, stride as isize, 1)
        }
    }

    /// The whole buffer read-only.
    ///
    /// # Safety
    /// No task may write any part of it while this reference lives.
    pub unsafe fn all(&self) -> &[f32] {
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

/// Per-worker scratch: worker `w` of a region owns `get(w)`.
#[derive(Debug)]
pub struct PerWorker<T>(Vec<UnsafeCell<T>>);

// SAFETY: the pool gives each running thread a distinct worker index.
unsafe impl<T: Send> Sync for PerWorker<T> {}

impl<T> PerWorker<T> {
    /// One `T` per worker.
    pub fn new(workers: usize, make: impl Fn() -> T) -> Self {
        Self(
            (0..workers.max(1))
                .map(|_| UnsafeCell::new(make()))
                .collect(),
        )
    }

    /// Workers served.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether there are none (never: at least one is made).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Scratch of worker `w`.
    ///
    /// # Safety
    /// Only the thread running as worker `w` of the current region may call this.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn get(&self, w: usize) -> &mut T {
        unsafe { &mut *self.0[w].get() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_runs_exactly_once_at_any_thread_count() {
        for threads in [1, 2, 3, 4] {
            let mut pool = WorkerPool::new(threads);
            for n in [0, 1, 2, 7, 64, 1000] {
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                let max_worker = AtomicUsize::new(0);
                pool.run(n, &|t, w| {
                    hits[t].fetch_add(1, Ordering::Relaxed);
                    max_worker.fetch_max(w, Ordering::Relaxed);
                });
                assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
                assert!(max_worker.load(Ordering::Relaxed) < threads);
            }
        }
    }

    #[test]
    fn a_panicking_task_reaches_the_caller_and_leaves_the_pool_usable() {
        for threads in [1, 2, 3] {
            let mut pool = WorkerPool::new(threads);
            let finished = AtomicUsize::new(0);
            let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.run(64, &|t, _| {
                    if t == 37 {
                        panic!("task 37 fails");
                    }
                    finished.fetch_add(1, Ordering::Relaxed);
                });
            }));
            assert!(
                caught.is_err(),
                "threads={threads}: the panic was swallowed"
            );
            if threads > 1 {
                // Every other task still ran to the end before `run` unwound.
                assert_eq!(finished.load(Ordering::Relaxed), 63);
            }
            let hits: Vec<AtomicUsize> = (0..100).map(|_| AtomicUsize::new(0)).collect();
            pool.run(100, &|t, _| {
                hits[t].fetch_add(1, Ordering::Relaxed);
            });
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
        }
    }

    #[test]
    fn workers_inherit_the_nice_value_of_the_thread_that_creates_the_pool() {
        // Why the daemon respawns the pool on its compute thread (`Workspace::respawn_pool`):
        // workers made on the main thread would compete with the I/O thread at its priority.
        fn my_nice() -> i32 {
            // SAFETY: getpriority on the calling thread's own tid.
            unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) }
        }
        let seen = std::thread::spawn(move || {
            let target = (my_nice() + 7).min(19);
            // SAFETY: setpriority on the calling thread's own tid (raising nice needs no privilege).
            unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, target) };
            let mut pool = WorkerPool::new(3);
            let seen: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(usize::MAX)).collect();
            // Enough tasks, each slow enough, that every worker claims some.
            pool.run(3000, &|_, w| {
                std::hint::black_box((0..2000).sum::<u64>());
                seen[w].store((my_nice() + 20) as usize, Ordering::Relaxed);
            });
            (
                target,
                seen.iter()
                    .map(|s| s.load(Ordering::Relaxed))
                    .collect::<Vec<_>>(),
            )
        })
        .join()
        .unwrap();
        let (target, by_worker) = seen;
        for nice in by_worker.into_iter().filter(|&n| n != usize::MAX) {
            assert_eq!(nice as i32 - 20, target);
        }
    }

    /// How often each worker (1 ..) left its wait to look at a region.
    fn wake_ups(pool: &WorkerPool) -> Vec<u64> {
        pool.shared.wakes[1..]
            .iter()
            .map(|c| c.0.load(Ordering::Relaxed))
            .collect()
    }

    #[test]
    fn idle_workers_do_not_spin_through_narrow_regions() {
        let threads = 8;
        let mut pool = WorkerPool::new(threads);
        let ran_by: Vec<AtomicUsize> = (0..threads).map(|_| AtomicUsize::new(0)).collect();
        let before = wake_ups(&pool);
        for _ in 0..2000 {
            pool.run(2, &|_, w| {
                std::hint::black_box((0..std::hint::black_box(2000u64)).sum::<u64>());
                ran_by[w].fetch_add(1, Ordering::Relaxed);
            });
        }
        // Worker 1 is woken for every region; once it has run, the others have had the same
        // chance to act on any wake-up they were sent (an unpark is kept until the next park).
        for _ in 0..10_000 {
            if wake_ups(&pool)[0] > before[0] {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert!(wake_ups(&pool)[0] > before[0], "worker 1 was woken");
        std::thread::sleep(SPIN_BEFORE_PARK * 1000);
        let woke: Vec<u64> = wake_ups(&pool)
            .iter()
            .zip(&before)
            .map(|(a, b)| a - b)
            .collect();
        let total: usize = ran_by.iter().map(|r| r.load(Ordering::Relaxed)).sum();
        assert_eq!(total, 4000);
        // Workers 2 .. 7 can get no task of a 2-task region (the caller and worker 1 take
        // them): they are never woken for one and never watch one.
        for w in 2..threads {
            assert_eq!(
                ran_by[w].load(Ordering::Relaxed),
                0,
                "worker {w} ran a task"
            );
            assert_eq!(woke[w - 1], 0, "worker {w} woke {} times", woke[w - 1]);
        }
        // A wide region still reaches every worker.
        let hits: Vec<AtomicUsize> = (0..64).map(|_| AtomicUsize::new(0)).collect();
        pool.run(64, &|t, _| {
            hits[t].fetch_add(1, Ordering::Relaxed);
        });
        assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
    }

    /// CPU time each worker thread has used [ns].
    fn worker_cpu_ns(pool: &WorkerPool) -> Vec<u64> {
        use std::os::unix::thread::JoinHandleExt;
        pool.workers
            .iter()
            .map(|w| {
                let mut clock: libc::clockid_t = 0;
                let mut ts = libc::timespec {
                    tv_sec: 0,
                    tv_nsec: 0,
                };
                // SAFETY: a live thread's pthread handle and valid out-pointers.
                unsafe {
                    assert_eq!(libc::pthread_getcpuclockid(w.as_pthread_t(), &mut clock), 0);
                    assert_eq!(libc::clock_gettime(clock, &mut ts), 0);
                }
                ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
            })
            .collect()
    }

    #[test]
    fn idle_workers_stop_watching_for_work_and_sleep() {
        let mut pool = WorkerPool::new(3);
        pool.run(64, &|_, _| {
            std::hint::black_box((0..2000).sum::<u64>());
        });
        // Well past the watch bound: every worker has parked.
        std::thread::sleep(SPIN_BEFORE_PARK * 200);
        let before = worker_cpu_ns(&pool);
        std::thread::sleep(std::time::Duration::from_millis(200));
        let after = worker_cpu_ns(&pool);
        for (w, (a, b)) in after.iter().zip(&before).enumerate() {
            // A worker that kept spinning would use ~200 ms here; a parked one uses none.
            assert!(
                a - b < 5_000_000,
                "worker {w} used {} µs idle",
                (a - b) / 1000
            );
        }
        // And the pool still runs regions after sleeping.
        let hits = AtomicUsize::new(0);
        pool.run(10, &|_, _| {
            hits.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(hits.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn disjoint_parts_written_in_parallel_land_where_they_belong() {
        let mut pool = WorkerPool::new(3);
        let mut buf = vec![0.0f32; 4096];
        {
            let d = Disjoint::new(&mut buf);
            pool.run(64, &|t, _| {
                // SAFETY: task t owns [64·t, 64·t + 64).
                let part = unsafe { d.part(t * 64, 64) };
                part.iter_mut().for_each(|v| *v = t as f32);
            });
        }
        for (i, v) in buf.iter().enumerate() {
            assert_eq!(*v, (i / 64) as f32);
        }
    }
}
