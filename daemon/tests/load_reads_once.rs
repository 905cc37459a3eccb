//! `app::load` and the log's provenance read each file of the configuration once (counted by
//! inotify): a second read can
//! find another file at the path (a deploy in progress), and the daemon would then score
//! candidates with one action adapter while the robot follows positions from another.

use std::path::{Path, PathBuf};

use daemon::config::DaemonConfig;

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets")
}

/// Opens of each watched file between creation and `count`.
struct OpenCounter {
    fd: i32,
    watches: Vec<(i32, PathBuf)>,
}

impl OpenCounter {
    fn new(paths: &[&Path]) -> Self {
        // SAFETY: plain syscalls on our own descriptor; the paths are NUL-terminated copies.
        let fd = unsafe { libc::inotify_init1(libc::IN_NONBLOCK | libc::IN_CLOEXEC) };
        assert!(
            fd >= 0,
            "inotify_init1: {}",
            std::io::Error::last_os_error()
        );
        let watches = paths
            .iter()
            .map(|p| {
                let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).unwrap();
                let wd = unsafe { libc::inotify_add_watch(fd, c.as_ptr(), libc::IN_OPEN) };
                assert!(
                    wd >= 0,
                    "{}: {}",
                    p.display(),
                    std::io::Error::last_os_error()
                );
                (wd, p.to_path_buf())
            })
            .collect();
        Self { fd, watches }
    }

    fn count(&self) -> Vec<(PathBuf, usize)> {
        let mut counts: Vec<(PathBuf, usize)> =
            self.watches.iter().map(|(_, p)| (p.clone(), 0)).collect();
        let mut buf = [0u8; 4096];
        loop {
            // SAFETY: reads into our own buffer.
            let n = unsafe { libc::read(self.fd, buf.as_mut_ptr().cast(), buf.len()) };
            if n <= 0 {
                break;
            }
            let mut at = 0usize;
            while at + std::mem::size_of::<libc::inotify_event>() <= n as usize {
                // SAFETY: the kernel wrote whole events; read_unaligned copes with the offset.
                let ev: libc::inotify_event =
                    unsafe { std::ptr::read_unaligned(buf.as_ptr().add(at).cast()) };
                if ev.mask & libc::IN_OPEN != 0 {
                    if let Some(i) = self.watches.iter().position(|(wd, _)| *wd == ev.wd) {
                        counts[i].1 += 1;
                    }
                }
                at += std::mem::size_of::<libc::inotify_event>() + ev.len as usize;
            }
        }
        counts
    }
}

#[test]
fn every_configured_file_is_read_once() {
    // Private copies: other tests running beside this one read the shared assets.
    let dir = std::env::temp_dir().join(format!("weaverd-reads-once-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut c = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    c.planner.max_candidates = 2;
    let copy = |path: &mut PathBuf, name: &str| {
        let to = dir.join(name);
        std::fs::copy(&*path, &to).unwrap();
        *path = to;
    };
    copy(&mut c.model.config, "config.yaml");
    copy(&mut c.model.weights, "model.safetensors");
    copy(&mut c.model.norm_stats, "norm_stats.json");
    copy(&mut c.adapter.weights, "adapter.weights");
    let paths = [
        c.model.config.clone(),
        c.model.weights.clone(),
        c.model.norm_stats.clone(),
        c.adapter.weights.clone(),
    ];
    let counter = OpenCounter::new(&paths.iter().map(PathBuf::as_path).collect::<Vec<_>>());
    let loaded = daemon::app::load(c).unwrap();
    // The log's provenance attaches the norm stats the adapter normalises with: the same bytes,
    // not a second read (which could attach another file's than the decisions used).
    let context = daemon::provenance::log_context(
        &loaded.config,
        &loaded.model.model_id(),
        &loaded.model_yaml,
        &loaded.norm_stats_json,
        None,
    );
    let attached = context
        .attachments
        .iter()
        .find(|a| a.name == weaver_log::attachment_names::NORM_STATS)
        .expect("norm stats attached");
    let counts = counter.count();
    assert_eq!(attached.data, std::fs::read(&paths[2]).unwrap());
    drop(loaded);
    std::fs::remove_dir_all(&dir).ok();
    for (path, opens) in &counts {
        assert_eq!(
            *opens,
            1,
            "{} opened {opens} times: {counts:?}",
            path.display()
        );
    }
}
