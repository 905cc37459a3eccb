//! The `cpu-hogs` load: one busy loop pinned to each CPU, and the check that they ran.

use std::time::{Duration, Instant};

use super::table::Row;
use crate::harness::Proc;

/// Least share of its CPU a hog must have been busy over the run. A hog shares its CPU fairly
/// with the daemon's compute worker there, which under the hogs computes nearly all the time
/// (each decision runs to its deadline), so about half is what it gets (measured 37–46 % on a
/// 2-core machine); a quarter leaves room for the simulator and the machine's other work,
/// while a hog that exited, never started or was never scheduled shows about none.
pub const HOG_MIN_CPU_SHARE: f64 = 0.25;

/// Busy-loops for `seconds` on `cpu` (pinned; `None`: wherever the scheduler puts it): the
/// `cpu-hogs` load, killed by the parent earlier.
pub fn hog(seconds: f64, cpu: Option<usize>) {
    if let Some(cpu) = cpu.filter(|&c| c < libc::CPU_SETSIZE as usize) {
        // SAFETY: a local cpu_set_t with one CPU, applied to the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    // No end (run until killed) for a time past what an Instant can hold.
    let end = Duration::try_from_secs_f64(seconds.max(0.0))
        .ok()
        .and_then(|d| Instant::now().checked_add(d));
    let mut x = 1u64;
    while end.is_none_or(|end| Instant::now() < end) {
        for _ in 0..100_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }
}

/// Whether hog `label` loaded its CPU over `wall`: still running (`exited`: how it ended, if
/// it did) and busy for at least [`HOG_MIN_CPU_SHARE`] of it (`cpu_ms`: its CPU time, `None`
/// if unreadable). `Ok`: its share; `Err`: the problem.
pub fn hog_verdict(
    label: &str,
    exited: Option<String>,
    cpu_ms: Option<f64>,
    wall: Duration,
) -> Result<f64, String> {
    if let Some(how) = exited {
        return Err(format!(
            "{label} exited before the scenario ended ({how}): its CPU was not loaded"
        ));
    }
    let wall_ms = wall.as_secs_f64() * 1e3;
    let Some(cpu_ms) = cpu_ms else {
        return Err(format!("{label}: its CPU time could not be read"));
    };
    let share = cpu_ms / wall_ms.max(1e-9);
    if share < HOG_MIN_CPU_SHARE {
        return Err(format!(
            "{label} was busy {cpu_ms:.0} ms of {wall_ms:.0} ms ({:.0} % < {:.0} %): its CPU was \
             not loaded as the scenario says",
            100.0 * share,
            100.0 * HOG_MIN_CPU_SHARE
        ));
    }
    Ok(share)
}

/// Whether every hog still runs and loaded its CPU for the `wall` time since they started (the
/// scenario's load is otherwise only assumed); each hog's share of its CPU goes into a note.
pub fn check_hogs(hogs: &mut [Proc], cpus: &[usize], wall: Duration, row: &mut Row) {
    let mut shares = Vec::new();
    for (hog, cpu) in hogs.iter_mut().zip(cpus) {
        // CPU time first: a hog that exited is reaped by try_wait and its /proc entry goes.
        let cpu_ms = crate::cpuload::process_cpu_ms(hog.child.id());
        let exited = match hog.child.try_wait() {
            Ok(Some(status)) => Some(status.to_string()),
            Ok(None) => None,
            Err(e) => Some(e.to_string()),
        };
        match hog_verdict(&format!("hog-{cpu}"), exited, cpu_ms, wall) {
            Ok(share) => shares.push(format!("{:.0} %", 100.0 * share)),
            Err(problem) => row.problems.push(problem),
        }
    }
    if !shares.is_empty() {
        row.notes.push(format!(
            "CPU hogs ran {:.1} s, each busy this share of its CPU: {}",
            wall.as_secs_f64(),
            shares.join(", ")
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The hogs must load the CPUs they are meant for: each pins itself to its CPU.
    #[test]
    fn a_hog_pins_itself_to_its_cpu() {
        let cpus = crate::cpuload::allowed_cpus();
        assert!(!cpus.is_empty());
        let last = *cpus.last().unwrap();
        let pinned = std::thread::spawn(move || {
            hog(0.0, Some(last));
            crate::cpuload::allowed_cpus()
        })
        .join()
        .unwrap();
        assert_eq!(pinned, vec![last]);
    }

    #[test]
    fn a_hog_that_exited_or_barely_ran_fails_the_cpu_hogs_row() {
        let wall = Duration::from_secs(4);
        let exited = hog_verdict("hog-0", Some("exit status: 2".into()), Some(3900.0), wall);
        assert!(exited.unwrap_err().contains("hog-0 exited"));
        let starved = hog_verdict("hog-1", None, Some(400.0), wall).unwrap_err();
        assert!(
            starved.contains("hog-1 was busy 400 ms of 4000 ms"),
            "{starved}"
        );
        assert!(hog_verdict("hog-1", None, None, wall).is_err());
        let share = hog_verdict("hog-1", None, Some(3600.0), wall).unwrap();
        assert!((share - 0.9).abs() < 1e-9);
    }
}
