//! Shared test helpers: locating `../shared` from the workspace and a deterministic RNG.
#![allow(dead_code)]

use std::path::PathBuf;

pub mod limit_checks;

/// `/…/shared`: the read-only fixtures and weights beside the repository.
pub fn shared_dir() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for base in manifest.ancestors() {
        let candidate = base.join("shared");
        if candidate.join("fixtures").is_dir() {
            return candidate;
        }
    }
    panic!("no shared/fixtures above {}", manifest.display());
}

pub fn adapter_fixture_dir() -> PathBuf {
    shared_dir().join("fixtures/adapter")
}

pub fn adapter_weights() -> PathBuf {
    shared_dir().join("weights/weaver-action-adapter/model2_15_14.pth")
}

/// SplitMix64: tiny, seeded, reproducible across platforms.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
}

/// The test venv's Python with the pinned packages of tools/python/requirements.txt (the official
/// `ruckig` wheel): `$WEAVER_PYTHON` (tools/test.sh sets it), else the `target/weaver-venv` that
/// tools/test.sh creates. Panics with instructions when neither exists: an oracle test must not
/// pass silently without its oracle.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("WEAVER_PYTHON") {
        let p = PathBuf::from(p);
        assert!(
            p.exists(),
            "WEAVER_PYTHON={} does not exist; run tools/test.sh",
            p.display()
        );
        return p;
    }
    let venv =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/weaver-venv/bin/python");
    assert!(
        venv.exists(),
        "no Python test environment: {} is missing and WEAVER_PYTHON is unset. Run the test \
         suite with `tools/test.sh` (it creates the venv with ruckig==0.19.4), or set \
         WEAVER_PYTHON to a Python that has the packages of tools/python/requirements.txt",
        venv.display()
    );
    venv
}

/// Makes the freshly built program at `path` executable (0755). A compiler spawned while another
/// test thread of the same process is inside iceoryx2 inherits the umask iceoryx2 sets for a
/// moment, process-wide, to create a socket: the linker then writes the program 0600 and running
/// it fails with "Permission denied".
pub fn make_executable(path: &std::path::Path) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
        .unwrap_or_else(|e| panic!("chmod {}: {e}", path.display()));
}
