//! Gives the shared library the SONAME `libweaver_plugin.so.<ABI>`, the ABI being
//! `WEAVER_PLUGIN_ABI_VERSION` of the public header (which `plugin_stats` holds equal to
//! `ffi::ABI_VERSION`). A loop binary records that name, so the dynamic loader refuses to start
//! it against a library of another C ABI (missing file) instead of letting it call functions whose
//! meaning or layout changed; `install-plugin.sh` installs the library under that name.

fn main() {
    let header = std::path::Path::new("../include/weaver_plugin.h");
    println!("cargo:rerun-if-changed={}", header.display());
    let text = std::fs::read_to_string(header)
        .unwrap_or_else(|e| panic!("the plugin's header {}: {e}", header.display()));
    let abi: u32 = text
        .lines()
        .find_map(|l| l.strip_prefix("#define WEAVER_PLUGIN_ABI_VERSION "))
        .and_then(|v| v.trim().trim_end_matches('u').parse().ok())
        .expect("#define WEAVER_PLUGIN_ABI_VERSION <n>u in weaver_plugin.h");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libweaver_plugin.so.{abi}");
    }
}
