#!/usr/bin/env bash
# The main job in one command: build every program (release), then run weaver-demo, which starts
# weaverd and weaver-sim as separate processes, shows a live status line, writes the MCAP log and
# prints its audit summary. Options pass through: --seconds N (default 20), --out DIR, --candidates B.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
cargo build --release --quiet -p daemon -p tools --bins
exec "$ROOT/target/release/weaver-demo" "$@"
