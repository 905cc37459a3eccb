#!/usr/bin/env bash
# One prepared device check of the CUDA backend, for a GPU machine that has only the NVIDIA
# driver and the CUDA 12 runtime libraries (libcuda, libnvrtc, libcublasLt): no Rust toolchain.
# It runs prebuilt binaries, built where Rust is, with
#     cargo build --release -p tools --features cuda --bin weaver-golden --bin weaver-bench
#     cargo build --release -p daemon --features cuda --bin weaverd
# and carried to the GPU machine (target/release/{weaver-golden,weaver-bench,weaverd}).
#
# Checks, then one summary:
#   1. the device and the libraries are there (nvidia-smi, ldconfig);
#   2. every fixture in FIXTURES on the device in f32: rewards/values/advantages at the CPU
#      rollout tolerance and the expected `best` (weaver-golden --backend cuda --precision f32);
#   3. the same fixtures in bf16: error against the fixture and against the device f32 run
#      reported, `best` must agree;
#   4. weaverd --check-config on the tiny model with --backend cuda (start-up + warm-up decision);
#   5. the full-size bench: weaver-bench --backend cuda --config full --batch 1,4,8 (h 3, S 4),
#      and the issue's goal at B = 4: ≥ 0.5 of the in-run cuBLASLt bf16 roofline and ≤ 600 ms.
# Usage: tools/gpu-check.sh [BIN_DIR]   (FIXTURES=dir overrides the fixture folder)
# Exit 0 only when every check passes.
set -u
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${1:-$ROOT/target/release}"
FIXTURES="${FIXTURES:-}"
for cand in "$ROOT/shared/fixtures" "$ROOT/../shared/fixtures"; do
    [ -z "$FIXTURES" ] && [ -d "$cand" ] && FIXTURES="$cand"
done
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"
summary=()
fails=0
note() { summary+=("$1"); }
check() { # name, status
    if [ "$2" = 0 ]; then note "PASS  $1"; else note "FAIL  $1 (exit $2)"; fails=$((fails + 1)); fi
}

echo "== device"
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv | tee "$OUT/device.txt"
else
    echo "nvidia-smi not found"
fi
for lib in libcuda.so libnvrtc.so libcublasLt.so; do
    if ldconfig -p 2>/dev/null | grep -q "$lib"; then
        note "ok    $lib found"
    else
        note "WARN  $lib not in the ldconfig cache (LD_LIBRARY_PATH may still provide it)"
    fi
done
for b in weaver-golden weaver-bench weaverd; do
    if [ ! -x "$BIN/$b" ]; then
        echo "missing $BIN/$b (build it with --features cuda, see the header)"
        exit 2
    fi
done
if [ -z "$FIXTURES" ] || [ ! -d "$FIXTURES" ]; then
    echo "no fixture folder (set FIXTURES)"
    exit 2
fi

for fx in "$FIXTURES"/weaver-*; do
    [ -f "$fx/expected.safetensors" ] || continue
    name="$(basename "$fx")"
    for p in f32 bf16; do
        echo "== $name $p"
        "$BIN/weaver-golden" "$fx" --backend cuda --precision "$p" 2>&1 | tee "$OUT/golden-$name-$p.txt"
        check "golden $name $p" "${PIPESTATUS[0]}"
    done
done

if [ -f "$ROOT/tools/assets/weaverd-tiny.toml" ]; then
    echo "== weaverd --check-config --backend cuda"
    "$BIN/weaverd" --check-config "$ROOT/tools/assets/weaverd-tiny.toml" --backend cuda --precision f32 2>&1 | tee "$OUT/weaverd.txt"
    check "weaverd --check-config --backend cuda (tiny, f32)" "${PIPESTATUS[0]}"
fi

echo "== bench (full size, random weights)"
"$BIN/weaver-bench" --backend cuda --config full --batch 1,4,8 --runs 5 --json \
    --tiny-dir "$FIXTURES/weaver-tiny-steer" 2>&1 | tee "$OUT/bench.jsonl"
bench_rc="${PIPESTATUS[0]}"
check "bench full B=1,4,8" "$bench_rc"
if [ "$bench_rc" = 0 ]; then
    b4="$(grep '"batch":4,' "$OUT/bench.jsonl" | head -1)"
    ratio="$(echo "$b4" | sed -n 's/.*"ratio":\([0-9.]*\).*/\1/p')"
    ms="$(echo "$b4" | sed -n 's/.*"ms_median":\([0-9.]*\).*/\1/p')"
    if [ -n "$ratio" ] && awk "BEGIN{exit !($ratio >= 0.5)}"; then
        note "PASS  goal B=4: $ratio of the bf16 roofline (≥ 0.5)"
    else
        note "FAIL  goal B=4: ratio ${ratio:-?} < 0.5 of the bf16 roofline"
        fails=$((fails + 1))
    fi
    if [ -n "$ms" ] && awk "BEGIN{exit !($ms <= 600)}"; then
        note "PASS  goal B=4: $ms ms per decision (≤ 600 ms window)"
    else
        note "FAIL  goal B=4: ${ms:-?} ms per decision (> 600 ms window)"
        fails=$((fails + 1))
    fi
fi

echo
echo "== summary (logs in $OUT)"
printf '%s\n' "${summary[@]}"
echo "$fails check(s) failed"
[ "$fails" = 0 ]
