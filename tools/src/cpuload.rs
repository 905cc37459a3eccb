//! CPU time of the machine and of single processes, from `/proc`: what a benchmark needs to say
//! whether anything else ran while it timed, and to let a process it drives go idle first.
//!
//! Granularity is the kernel's clock tick (`_SC_CLK_TCK`, usually 10 ms per CPU), so compare
//! these over intervals of seconds, not over one short decision.

use std::time::{Duration, Instant};

fn tick_ms() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    1e3 / if hz > 0 { hz as f64 } else { 100.0 }
}

/// The CPUs in the calling thread's affinity mask, ascending.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t filled by sched_getaffinity for the calling thread, then read.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return vec![0];
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&cpu| libc::CPU_ISSET(cpu, &set))
            .collect()
    }
}

/// CPU time the CPUs in `cpus` spent not idle since boot [ms]: user, nice, system, irq, softirq
/// and steal (time the hypervisor gave to other guests is time this machine's work did not get).
pub fn cpus_busy_ms(cpus: &[usize]) -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let mut busy = 0u64;
    for line in stat.lines() {
        let mut fields = line.split_whitespace();
        let Some(cpu) = fields
            .next()
            .and_then(|name| name.strip_prefix("cpu"))
            .and_then(|n| n.parse::<usize>().ok())
        else {
            continue;
        };
        if !cpus.contains(&cpu) {
            continue;
        }
        let v: Vec<u64> = fields.map(|x| x.parse().ok()).collect::<Option<_>>()?;
        // user nice system idle iowait irq softirq steal (guest time is already inside user).
        busy += v.first()? + v.get(1)? + v.get(2)? + v.get(5)? + v.get(6)? + v.get(7)?;
    }
    Some(busy as f64 * tick_ms())
}

/// User + system CPU time of process `pid` (all its threads) [ms].
pub fn process_cpu_ms(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces and parentheses: fields count after the last ')'.
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // rest[0] is field 3 (state); utime and stime are fields 14 and 15.
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) as f64 * tick_ms())
}

/// Time the threads of process `pid` have run on a CPU [ns], summed from each thread's
/// `/proc/<pid>/task/<tid>/schedstat` (nanosecond resolution, unlike the tick counts of `stat`).
/// None where the kernel keeps no schedstat or the process is gone.
pub fn process_runtime_ns(pid: u32) -> Option<u64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut total = 0u64;
    let mut any = false;
    for task in tasks.flatten() {
        // A thread that exits between the listing and the read simply stops counting.
        let Ok(text) = std::fs::read_to_string(task.path().join("schedstat")) else {
            continue;
        };
        if let Some(ns) = text
            .split_whitespace()
            .next()
            .and_then(|v| v.parse::<u64>().ok())
        {
            total += ns;
            any = true;
        }
    }
    any.then_some(total)
}

/// Wait until process `pid` stops using CPU, at most `cap`; returns how long it waited. Idle
/// means its threads together ran less than a tenth of the time over two consecutive 10 ms
/// polls: a process merely starved by load still runs more than that, one whose threads sleep
/// runs ~0. A runtime whose worker threads spin after their work (libgomp's default) would
/// otherwise take a core from what runs next. Without schedstat it waits for the tick count of
/// `stat` to stand still over two polls.
pub fn wait_idle(pid: u32, cap: Duration) -> Duration {
    let start = Instant::now();
    let poll = Duration::from_millis(10);
    let busy_ns = poll.as_nanos() as f64 / 10.0;
    let sample = || -> Option<f64> {
        match process_runtime_ns(pid) {
            Some(ns) => Some(ns as f64),
            None => process_cpu_ms(pid).map(|ms| ms * 1e6),
        }
    };
    let Some(mut last) = sample() else {
        return start.elapsed();
    };
    let mut still = 0;
    while still < 2 && start.elapsed() < cap {
        std::thread::sleep(poll);
        let Some(now) = sample() else { break };
        still = if now - last < busy_ns { still + 1 } else { 0 };
        last = now;
    }
    start.elapsed()
}

/// What ran besides the measured processes over an interval, on the CPUs this process may run
/// on (its affinity mask at the start; load elsewhere contends nothing of ours).
#[derive(Debug, Clone)]
pub struct LoadWindow {
    start: Instant,
    cpus: Vec<usize>,
    machine_ms: Option<f64>,
    own_ms: f64,
    child_ms: Option<f64>,
    child: Option<u32>,
}

/// [`LoadWindow::finish`]'s account.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherLoad {
    /// Wall time of the window [ms].
    pub wall_ms: f64,
    /// CPU time our CPUs spent on anything but this process and the child [ms] (≥ 0).
    pub other_cpu_ms: f64,
}

impl OtherLoad {
    /// Share of one CPU the rest of the machine used on average.
    pub fn other_cores(&self) -> f64 {
        self.other_cpu_ms / self.wall_ms.max(1e-9)
    }
}

impl LoadWindow {
    /// Start a window that counts this process and, if given, the child `pid` as measured.
    pub fn start(child: Option<u32>) -> Self {
        let cpus = allowed_cpus();
        Self {
            start: Instant::now(),
            machine_ms: cpus_busy_ms(&cpus),
            cpus,
            own_ms: own_cpu_ms(),
            child_ms: child.and_then(process_cpu_ms),
            child,
        }
    }

    /// The account, or None where `/proc` could not be read.
    pub fn finish(&self) -> Option<OtherLoad> {
        let machine = cpus_busy_ms(&self.cpus)? - self.machine_ms?;
        let own = own_cpu_ms() - self.own_ms;
        let child = match self.child {
            Some(pid) => process_cpu_ms(pid)? - self.child_ms?,
            None => 0.0,
        };
        Some(OtherLoad {
            wall_ms: self.start.elapsed().as_secs_f64() * 1e3,
            other_cpu_ms: (machine - own - child).max(0.0),
        })
    }
}

/// CPU time of this whole process [ms] (all threads).
pub fn own_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer for clock_gettime.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harness::Reaped;
    use std::process::{Command, Stdio};

    #[test]
    fn wait_idle_returns_only_after_the_child_stops_burning_cpu() {
        // Busy for a few hundred ms of CPU, then asleep.
        let child = Reaped(
            Command::new("sh")
                .arg("-c")
                .arg("i=0; while [ $i -lt 300000 ]; do i=$((i+1)); done; sleep 20")
                .stdout(Stdio::null())
                .spawn()
                .unwrap(),
        );
        let pid = child.0.id();
        wait_idle(pid, Duration::from_secs(30));
        let at_return = process_cpu_ms(pid).unwrap();
        let ns_at_return = process_runtime_ns(pid);
        std::thread::sleep(Duration::from_millis(100));
        let later = process_cpu_ms(pid).unwrap();
        let ns_later = process_runtime_ns(pid);
        drop(child);
        // It waited for the loop: the loop's CPU time was spent before the return, none after.
        assert!(
            at_return >= 50.0,
            "returned after {at_return} ms of child CPU"
        );
        assert!(
            later - at_return <= 10.0,
            "{at_return} → {later} ms: still busy"
        );
        if let (Some(a), Some(b)) = (ns_at_return, ns_later) {
            assert!(
                b - a < 5_000_000,
                "{a} → {b} ns of run time after the return"
            );
        }
    }

    /// A process that runs only a third of the time (as one starved by load would) is not idle.
    #[test]
    fn a_process_running_a_third_of_the_time_is_not_idle() {
        // 60 cycles of ≈ 3 ms busy (dash: ≈ 1.6 µs per iteration) and 6 ms asleep, then asleep.
        let child = Reaped(Command::new("sh")
            .arg("-c")
            .arg(
                "c=0; while [ $c -lt 60 ]; do i=0; while [ $i -lt 1800 ]; do i=$((i+1)); done; \
                 sleep 0.006; c=$((c+1)); done; sleep 20",
            )
            .spawn()
            .unwrap());
        let pid = child.0.id();
        wait_idle(pid, Duration::from_secs(30));
        let at_return = process_runtime_ns(pid);
        std::thread::sleep(Duration::from_millis(100));
        let later = process_runtime_ns(pid);
        drop(child);
        let (a, b) = (at_return.unwrap(), later.unwrap());
        assert!(
            b - a < 5_000_000,
            "{a} → {b} ns: returned while it still ran"
        );
    }

    #[test]
    fn a_busy_process_beside_the_window_is_counted_as_other_load() {
        let hog = Reaped::busy_loop();
        let window = LoadWindow::start(None);
        std::thread::sleep(Duration::from_millis(1500));
        let load = window.finish().unwrap();
        drop(hog);
        // The hog had a CPU to itself while this process slept (close to one core; on a machine
        // loaded by other tests still a good part of one).
        assert!(load.other_cores() > 0.15, "{load:?}");
    }

    /// Load on a CPU this thread may not run on contends nothing of its work.
    #[test]
    fn load_outside_the_affinity_mask_is_not_counted() {
        use std::os::unix::process::CommandExt;
        let cpus = allowed_cpus();
        if cpus.len() < 2 {
            eprintln!("one CPU only: nothing lies outside the mask");
            return;
        }
        let (mine, other) = (cpus[0], cpus[1]);
        let all = LoadWindow::start(None);
        // SAFETY: a local cpu_set_t with one CPU, applied to this test's thread.
        unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            libc::CPU_SET(mine, &mut set);
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
        }
        let narrow = LoadWindow::start(None);
        let mut cmd = Command::new("sh");
        cmd.arg("-c").arg("while :; do :; done");
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(other, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
                Ok(())
            });
        }
        let hog = Reaped(cmd.spawn().unwrap());
        std::thread::sleep(Duration::from_millis(1000));
        let hog_ms = process_cpu_ms(hog.0.id()).unwrap();
        let (wide, narrow) = (all.finish().unwrap(), narrow.finish().unwrap());
        drop(hog);
        assert!(hog_ms >= 200.0, "the hog ran {hog_ms} ms");
        // The wide window saw the hog on the other CPU; the narrow one (this CPU only) did not.
        assert!(
            wide.other_cpu_ms - narrow.other_cpu_ms >= hog_ms / 2.0,
            "{wide:?} vs {narrow:?}, hog {hog_ms} ms"
        );
    }

    #[test]
    fn the_measured_child_is_not_other_load() {
        let child = Reaped(
            Command::new("sh")
                .arg("-c")
                .arg("i=0; while [ $i -lt 300000 ]; do i=$((i+1)); done; sleep 20")
                .spawn()
                .unwrap(),
        );
        let pid = child.0.id();
        // Two windows over the same interval, one counting the child as measured.
        let with_child = LoadWindow::start(Some(pid));
        let without = LoadWindow::start(None);
        let c0 = process_cpu_ms(pid).unwrap();
        wait_idle(pid, Duration::from_secs(30));
        let c1 = process_cpu_ms(pid).unwrap();
        let (a, b) = (with_child.finish().unwrap(), without.finish().unwrap());
        drop(child);
        assert!(c1 - c0 >= 50.0, "child CPU {c0} → {c1} ms");
        // Whatever else the machine did is in both; the child's own CPU only in `without`.
        let moved = b.other_cpu_ms - a.other_cpu_ms;
        assert!(
            moved >= (c1 - c0) - 30.0,
            "{a:?} {b:?}, child {} ms",
            c1 - c0
        );
    }
}
