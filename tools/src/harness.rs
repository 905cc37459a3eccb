//! Running the system's programs as real child processes: spawn with output to files, signal,
//! crash (SIGKILL) and always reap (an unreaped zombie keeps its iceoryx2 node looking alive),
//! and read `/proc` for resident memory. Used by weaver-demo, weaver-stress and the tests.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A sibling program of the running executable (`target/<profile>/<name>`), whether the caller
/// is a program in `target/<profile>/` or a test in `target/<profile>/deps/`.
pub fn sibling_program(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    [dir.to_path_buf(), dir.parent()?.to_path_buf()]
        .into_iter()
        .map(|d| d.join(name))
        .find(|p| p.exists())
}

/// Resident set size of process `pid` [KiB] (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Any child killed (SIGKILL) and reaped on drop, whatever ends its owner's scope (a failed
/// assertion included): for helpers such as a test's busy loop, which would otherwise hold a CPU
/// until reboot. [`Proc`] is the same for the system's programs, with output to files.
pub struct Reaped(pub Child);

impl Reaped {
    /// `sh -c 'while :; do :; done'`: one CPU's worth of load wherever the scheduler puts it,
    /// until dropped.
    pub fn busy_loop() -> Self {
        Self(
            Command::new("sh")
                .arg("-c")
                .arg("while :; do :; done")
                .spawn()
                .expect("sh runs"),
        )
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A child process that is killed (SIGKILL) and reaped on drop: an unreaped zombie would keep
/// its iceoryx2 node looking alive.
pub struct Proc {
    pub child: Child,
    pub stderr_path: PathBuf,
    pub stdout_path: PathBuf,
}

impl Proc {
    /// Spawns `program args…` with stdout/stderr into files in `dir`.
    pub fn spawn(program: &Path, args: &[String], dir: &Path, label: &str) -> Proc {
        let stdout_path = dir.join(format!("{label}.stdout"));
        let stderr_path = dir.join(format!("{label}.stderr"));
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout_path).expect("stdout file"))
            .stderr(std::fs::File::create(&stderr_path).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", program.display()));
        Proc {
            child,
            stderr_path,
            stdout_path,
        }
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, signal) };
    }

    /// SIGKILL and reap: simulates a crash.
    pub fn crash(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
    }

    /// Waits up to `timeout` for exit; kills on timeout. Returns the exit code if it exited.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<i32> {
        self.wait_timeout_ticking(timeout, || {})
    }

    /// [`Proc::wait_timeout`] that calls `tick` every 20 ms while it waits (progress of a long
    /// run; `tick` decides itself how often to draw).
    pub fn wait_timeout_ticking(
        &mut self,
        timeout: Duration,
        mut tick: impl FnMut(),
    ) -> Option<i32> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.code();
            }
            tick();
            std::thread::sleep(Duration::from_millis(20));
        }
        self.crash();
        None
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout_path).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.crash();
        }
    }
}
