#!/usr/bin/env bash
# `cargo install` of weaverd and the tools from a clean clone, as the README's *On a robot PC*
# documents: clones this repository's HEAD into a temporary directory, installs both packages from
# the clone (--locked, the committed Cargo.lock) into a temporary root, then runs the installed
# programs: `weaverd --version`, `weaverd --check-config` on the clone's tiny configuration, and
# `--help` of every tool. --debug and this checkout's target dir keep it cheap in CI: compiled
# dependencies are reused and only the workspace crates of the clone are built (a user's install
# drops both flags and builds release). Run by tools/test.sh on full runs; prints its duration.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TMP="$(mktemp -d "${TMPDIR:-/tmp}/weaver-install.XXXXXX")"
trap 'rm -rf "$TMP"' EXIT
log() { echo "tools/install-check.sh: $*" >&2; }
start=$(date +%s)

git clone --quiet "$ROOT" "$TMP/clone"
# No incremental cache for a one-off build of the clone (disk and time).
export CARGO_INCREMENTAL=0
for pkg in daemon tools; do
    cargo install --quiet --locked --debug --path "$TMP/clone/$pkg" --root "$TMP/root" \
        --target-dir "$ROOT/target"
done
BIN="$TMP/root/bin"
version="$(sed -n 's/^version = "\(.*\)"/\1/p' "$TMP/clone/Cargo.toml" | head -n1)"
got="$("$BIN/weaverd" --version)"
[ "$got" = "weaverd $version" ] || { log "weaverd --version printed '$got', not 'weaverd $version'"; exit 1; }
"$BIN/weaverd" --check-config "$TMP/clone/tools/assets/weaverd-tiny.toml" | grep -q "configuration OK" \
    || { log "installed weaverd rejected the clone's tools/assets/weaverd-tiny.toml"; exit 1; }
for tool in weaver-audit weaver-bench weaver-convert weaver-demo weaver-golden weaver-sim weaver-status weaver-stress; do
    [ -x "$BIN/$tool" ] || { log "$tool was not installed"; exit 1; }
    "$BIN/$tool" --help >/dev/null || { log "installed $tool --help failed"; exit 1; }
done
log "weaverd $version and 8 tools installed from a clean clone and run: $(( $(date +%s) - start )) s"
