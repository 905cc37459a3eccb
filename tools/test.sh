#!/usr/bin/env bash
# The whole test suite on a fresh machine, with its own one-time set-up:
#   1. a Python venv at target/weaver-venv with the pinned packages of tools/python/requirements.txt
#      (iceoryx2==0.10.0 for the interop tests, mcap for the MCAP read-back, ruckig as an oracle),
#      and one at target/weaver-torch-venv with tools/reference/requirements.txt (PyTorch, for the
#      port of the reference planner that weaver-bench times ours against);
#   2. a C compiler for the C-header layout test; cmake, g++ and pkg-config for the C++ package
#      test; Chromium for the HTML report's headless-browser test; clang-19 for the CUDA kernel
#      sources' PTX check;
#   3. the Python client installed into the venv as a user does (`pip install ./tools/python`);
#   4. `cargo build`, then (full runs only) the Python client's pytest suite against the built weaverd,
#      the reference port's pytest suite against the golden fixtures, and tools/install-check.sh (`cargo install` of weaverd and the tools from a clean clone);
#   5. `cargo test --workspace` with WEAVER_PYTHON / WEAVER_TORCH_PYTHON pointing at the venvs' Pythons.
# Idempotent: a second run reuses the venv unless requirements.txt changed.
# Arguments, if any, replace `--workspace` (e.g. `tools/test.sh -p shm_types --test python_interop`).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/target/weaver-venv"
REQS="$ROOT/tools/python/requirements.txt"

log() { echo "tools/test.sh: $*" >&2; }

APT_UPDATED=0
apt_install() {
    if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
        log "need the Debian package(s) $*; install them (as root: apt-get install $*) and rerun"
        return 1
    fi
    if [ "$APT_UPDATED" = 0 ]; then
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        APT_UPDATED=1
    fi
    log "installing $*"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

# --- C/C++ toolchain, browser --------------------------------------------------------------------
if ! command -v "${CC:-cc}" >/dev/null 2>&1; then
    apt_install gcc libc6-dev
fi
missing=()
command -v g++ >/dev/null 2>&1 || missing+=(g++)
command -v cmake >/dev/null 2>&1 || missing+=(cmake)
command -v pkg-config >/dev/null 2>&1 || missing+=(pkg-config)
# The HTML report test opens the report in a real headless browser.
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
# weaver-cuda compiles its NVRTC kernel sources to sm_90 PTX with clang's CUDA front end
# (no CUDA toolkit needed; ~50 MB).
command -v clang-19 >/dev/null 2>&1 || missing+=(clang-19)
# tools/install-check.sh installs from a clean clone of the repository.
command -v git >/dev/null 2>&1 || missing+=(git)
if [ "${#missing[@]}" -gt 0 ]; then
    apt_install "${missing[@]}"
fi

# --- Python venv -------------------------------------------------------------------------------
command -v python3 >/dev/null 2>&1 || apt_install python3

make_venv() {  # VENV
    rm -rf "$1"
    python3 -m venv "$1" >/dev/null 2>&1
}

# Falls back to `pip install --target` when no venv can be made (no ensurepip and not root):
# a wrapper script at the venv's python path puts the target dir on PYTHONPATH.
make_target_env() {  # VENV REQS
    rm -rf "$1"
    mkdir -p "$1/bin" "$1/site"
    python3 -m pip --version >/dev/null 2>&1 || apt_install python3-pip
    python3 -m pip install --quiet --disable-pip-version-check --target "$1/site" -r "$2"
    cat >"$1/bin/python" <<WRAP
#!/usr/bin/env bash
PYTHONPATH="$1/site\${PYTHONPATH:+:\$PYTHONPATH}" exec python3 "\$@"
WRAP
    chmod +x "$1/bin/python"
}

# A Python environment at VENV with exactly the pinned packages of REQS, rebuilt when REQS changes.
setup_env() {  # VENV REQS
    local stamp="$1/.weaver-requirements" want
    want="$(sha256sum "$2" | cut -d' ' -f1)"
    if [ ! -x "$1/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
        log "setting up $1"
        if make_venv "$1" || { apt_install python3-venv && make_venv "$1"; }; then
            "$1/bin/python" -m pip install --quiet --disable-pip-version-check -r "$2"
        else
            log "python3 -m venv unavailable; using pip install --target"
            make_target_env "$1" "$2"
        fi
        echo "$want" >"$stamp"
    fi
}

setup_env "$VENV" "$REQS"
"$VENV/bin/python" -c "import iceoryx2, mcap, ruckig, jsonschema, pytest" \
    || { log "the Python environment at $VENV is broken; delete it and rerun"; exit 1; }
export WEAVER_PYTHON="$VENV/bin/python"

# PyTorch for the port of the reference planner (tools/reference): its fixture tests and
# weaver-bench's reference arm. Its own environment: PyPI's torch wheel brings the CUDA
# libraries (~5.7 GB), which nothing else needs.
# Only runs that test the tools package need it (a partial run of another crate does not download it).
TORCH_VENV="$ROOT/target/weaver-torch-venv"
need_torch=0
[ "$#" -eq 0 ] && need_torch=1
for arg in "$@"; do
    case "$arg" in --workspace | tools | --package=tools | -ptools) need_torch=1 ;; esac
done
if [ "$need_torch" = 1 ]; then
    setup_env "$TORCH_VENV" "$ROOT/tools/reference/requirements.txt"
    "$TORCH_VENV/bin/python" -c "import torch, safetensors, yaml, pytest" \
        || { log "the Python environment at $TORCH_VENV is broken; delete it and rerun"; exit 1; }
    export WEAVER_TORCH_PYTHON="$TORCH_VENV/bin/python"
fi

# The Python client, installed the way a user installs it (README); reinstalled when it changes.
CLIENT_STAMP="$VENV/.weaver-client"
client="$(cat tools/python/pyproject.toml tools/python/weaver_client.py | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$CLIENT_STAMP" 2>/dev/null)" != "$client" ]; then
    log "pip install ./tools/python"
    if [ -d "$VENV/site" ]; then
        python3 -m pip install --quiet --disable-pip-version-check --no-deps --upgrade \
            --target "$VENV/site" ./tools/python
    else
        "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check ./tools/python
    fi
    echo "$client" >"$CLIENT_STAMP"
fi

# --- cargo tests -------------------------------------------------------------------------------
log "WEAVER_PYTHON=$WEAVER_PYTHON"
if [ "$#" -eq 0 ]; then
    set -- --workspace
fi
# The cross-process tests run the programs themselves (weaverd, weaver-sim, weaver-demo, …)
# and the C example links the plugin cdylib.
cargo build --workspace --lib --bins  # --lib: the plugin cdylib the C example links
# A pytest suite that must collect and pass (exit 5, nothing collected, is a failure too).
run_pytest() {  # PYTHON DIR
    log "pytest $2"
    set +e
    WEAVERD="$ROOT/target/debug/weaverd" "$1" -m pytest -q -p no:cacheprovider "$2"
    local rc=$?
    set -e
    case "$rc" in
        0) ;;
        5) log "pytest collected no tests from $2"; exit 1 ;;
        *) log "pytest failed (exit $rc)"; exit "$rc" ;;
    esac
}
if [ "$*" = "--workspace" ]; then
    # The Python client's own tests (the example policy runs against the weaverd just built), and
    # the PyTorch reference port against the golden fixtures.
    run_pytest "$WEAVER_PYTHON" tools/python/tests
    run_pytest "$WEAVER_TORCH_PYTHON" tools/reference/tests
    # The README's `cargo install` from a clean clone (reuses target/: workspace crates only).
    log "tools/install-check.sh"
    tools/install-check.sh
fi
cargo test "$@"
