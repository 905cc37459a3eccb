//! Stamps the build with the git commit it was built from (`WEAVER_GIT_SHA`), which every
//! decision log records: `CARGO_PKG_VERSION` is the same for every build, so an audit could not
//! tell which code made a decision. `unknown` outside a git checkout (a source tarball). The
//! commit only: uncommitted edits are not detected.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let sha = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=WEAVER_GIT_SHA={sha}");
    // A new commit moves HEAD's ref (or HEAD itself, detached); a checkout rewrites HEAD. Only
    // files that exist: cargo reruns the script at every build for a missing one.
    let mut watched = vec![git(&["rev-parse", "--git-path", "HEAD"])];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watched.push(git(&["rev-parse", "--git-path", &r]));
    }
    watched.push(git(&["rev-parse", "--git-path", "packed-refs"]));
    for path in watched.into_iter().flatten() {
        if std::path::Path::new(&path).exists() {
            println!("cargo:rerun-if-changed={path}");
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
