#!/usr/bin/env bash
# Installs the control-loop plugin for C and C++ users:
#   <prefix>/lib/libweaver_plugin.so.<ABI>            the adapters crate's cdylib (its SONAME)
#   <prefix>/lib/libweaver_plugin.so -> .so.<ABI>     what -lweaver_plugin finds at link time
#   <prefix>/lib/libweaver_plugin.a                   the staticlib
#   <prefix>/include/weaver_plugin.{h,hpp}            C ABI and the header-only C++17 wrapper
#   <prefix>/lib/cmake/weaver_plugin/*.cmake          find_package(weaver_plugin)
#   <prefix>/lib/pkgconfig/weaver_plugin.pc           pkg-config --cflags --libs weaver_plugin
# usage: adapters/install-plugin.sh [--prefix DIR (default /usr/local)] [--lib-dir DIR] [--ldconfig]
# Without --lib-dir it first runs `cargo build --release -p adapters` and installs from
# target/release; --lib-dir installs an already built libadapters.{so,a} (e.g. target/debug).
# As root into a system prefix (/usr, /usr/local), or with --ldconfig (a prefix listed in
# /etc/ld.so.conf.d/), it runs ldconfig; otherwise it prints how a binary finds the shared library
# at run time (an rpath, or LD_LIBRARY_PATH).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFIX=/usr/local
LIB_DIR=""
RUN_LDCONFIG=0
while [ "$#" -gt 0 ]; do
    case "$1" in
        --prefix) PREFIX="$2"; shift 2 ;;
        --lib-dir) LIB_DIR="$2"; shift 2 ;;
        --ldconfig) RUN_LDCONFIG=1; shift ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "install-plugin.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if [ -z "$LIB_DIR" ]; then
    (cd "$ROOT" && cargo build --release -p adapters)
    LIB_DIR="$ROOT/target/release"
fi
for f in libadapters.so libadapters.a; do
    [ -f "$LIB_DIR/$f" ] || { echo "install-plugin.sh: $LIB_DIR/$f is not built" >&2; exit 1; }
done
mkdir -p "$PREFIX"
PREFIX="$(cd "$PREFIX" && pwd)"
# The one version of the workspace ([workspace.package] in the root Cargo.toml).
VERSION="$(sed -n '/^\[workspace.package\]/,/^\[/s/^version *= *"\(.*\)"/\1/p' "$ROOT/Cargo.toml")"
[ -n "$VERSION" ] || { echo "install-plugin.sh: no workspace version in Cargo.toml" >&2; exit 1; }

# The C ABI version of the header installed beside the library: the library's SONAME carries it
# (adapters/plugin/build.rs), so a loop built against this header never loads another ABI.
ABI="$(sed -n 's/^#define WEAVER_PLUGIN_ABI_VERSION \([0-9][0-9]*\)u$/\1/p' "$ROOT/adapters/include/weaver_plugin.h")"
[ -n "$ABI" ] || { echo "install-plugin.sh: no WEAVER_PLUGIN_ABI_VERSION in weaver_plugin.h" >&2; exit 1; }
SONAME="libweaver_plugin.so.$ABI"
# The name as the dynamic string table holds it, NUL-terminated (so .so.1 is not .so.10).
if ! grep -q -a -P "libweaver_plugin\\.so\\.$ABI\\x00" "$LIB_DIR/libadapters.so"; then
    echo "install-plugin.sh: $LIB_DIR/libadapters.so has no SONAME $SONAME: built from another version of adapters/include/weaver_plugin.h; rebuild it (cargo build -p adapters --release)" >&2
    exit 1
fi

install -d "$PREFIX/lib/cmake/weaver_plugin" "$PREFIX/lib/pkgconfig" "$PREFIX/include"
install -m 0755 "$LIB_DIR/libadapters.so" "$PREFIX/lib/$SONAME"
# Replaces the file an install before versioned names left there.
ln -sfn "$SONAME" "$PREFIX/lib/libweaver_plugin.so"
install -m 0644 "$LIB_DIR/libadapters.a" "$PREFIX/lib/libweaver_plugin.a"
install -m 0644 "$ROOT/adapters/include/weaver_plugin.h" "$ROOT/adapters/include/weaver_plugin.hpp" \
    "$PREFIX/include/"
install -m 0644 "$ROOT/adapters/cmake/weaver_pluginConfig.cmake" "$PREFIX/lib/cmake/weaver_plugin/"
sed "s|@VERSION@|$VERSION|g" "$ROOT/adapters/cmake/weaver_pluginConfigVersion.cmake.in" \
    >"$PREFIX/lib/cmake/weaver_plugin/weaver_pluginConfigVersion.cmake"
sed -e "s|@VERSION@|$VERSION|g" -e "s|@PREFIX@|$PREFIX|g" "$ROOT/adapters/cmake/weaver_plugin.pc.in" \
    >"$PREFIX/lib/pkgconfig/weaver_plugin.pc"
echo "installed weaver_plugin $VERSION (C ABI $ABI, $SONAME) into $PREFIX" >&2
# The dynamic loader finds libweaver_plugin.so only through its cache or an rpath.
case "$PREFIX" in
    /usr | /usr/local)
        if [ "$(id -u)" = 0 ] && command -v ldconfig >/dev/null 2>&1; then RUN_LDCONFIG=1; fi ;;
esac
if [ "$RUN_LDCONFIG" = 1 ]; then
    ldconfig
    echo "ran ldconfig: $PREFIX/lib/$SONAME is in the loader cache" >&2
else
    cat >&2 <<EOF
$PREFIX/lib is not in the loader cache: link with an rpath, e.g.
  pkg-config: g++ ... \$(pkg-config --libs weaver_plugin) -Wl,-rpath,\$(pkg-config --variable=libdir weaver_plugin)
              (here: -Wl,-rpath,$PREFIX/lib)
  CMake: the build tree gets the rpath by itself; installed binaries need INSTALL_RPATH $PREFIX/lib
or run with LD_LIBRARY_PATH=$PREFIX/lib (or, as root, list $PREFIX/lib in /etc/ld.so.conf.d/ and run ldconfig).
EOF
fi
