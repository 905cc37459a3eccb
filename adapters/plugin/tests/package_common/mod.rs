//! The C package as the C and C++ tests link it: `install-plugin.sh` into a prefix of the test's
//! own, from this build's libraries. The shared library's SONAME is `libweaver_plugin.so.<ABI>`,
//! which a binary linked in the build tree would look for beside `libadapters.so` in vain.

#![allow(dead_code)] // each test file uses what it needs

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// adapters/: the plugin's headers, CMake package, install script and examples (beside the crate
/// in adapters/plugin).
pub fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `target/<profile>` of this build: the test binary lives in `target/<profile>/deps`.
pub fn target_profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

/// Runs `install-plugin.sh --prefix <prefix> --lib-dir <this build>`; panics unless it succeeds.
pub fn install_plugin(prefix: &Path) -> Output {
    let lib_dir = target_profile_dir();
    assert!(
        lib_dir.join("libadapters.so").exists(),
        "cdylib not built in {} (tools/test.sh builds it)",
        lib_dir.display()
    );
    let out = Command::new(crate_dir().join("install-plugin.sh"))
        .arg("--prefix")
        .arg(prefix)
        .arg("--lib-dir")
        .arg(&lib_dir)
        .output()
        .expect("install-plugin.sh runs");
    assert!(
        out.status.success(),
        "install-plugin.sh failed: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The C ABI version of the public header (`WEAVER_PLUGIN_ABI_VERSION`).
pub fn header_abi() -> u32 {
    let header = std::fs::read_to_string(crate_dir().join("include/weaver_plugin.h")).unwrap();
    header
        .lines()
        .find_map(|l| l.strip_prefix("#define WEAVER_PLUGIN_ABI_VERSION "))
        .and_then(|v| v.trim().trim_end_matches('u').parse().ok())
        .expect("WEAVER_PLUGIN_ABI_VERSION in weaver_plugin.h")
}
