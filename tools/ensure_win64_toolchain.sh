#!/bin/sh
# Make sure the win64 toolchain of tests/test_native_hosts.py is installed: the MinGW-w64 cross
# compiler (x86_64-w64-mingw32-gcc, Debian package gcc-mingw-w64-x86-64) and Wine for 64-bit
# programs (wine64, plus the wine launcher).
#
# Installs what is missing with apt-get when it runs as root on a system with apt-get; otherwise
# it says what is missing and how to install it. It always exits 0: without the toolchain the
# win64 tests skip, with that reason.
#
#   tools/ensure_win64_toolchain.sh            # e.g. from the Makefile before the tests
set -u

say() { echo "ensure_win64_toolchain: $*"; }

have_wine() {
    command -v wine64 >/dev/null 2>&1 || [ -x /usr/lib/wine/wine64 ] || command -v wine >/dev/null 2>&1
}

missing() {
    need=""
    command -v x86_64-w64-mingw32-gcc >/dev/null 2>&1 || need="$need gcc-mingw-w64-x86-64"
    have_wine || need="$need wine64 wine"
    echo "$need"
}

need=$(missing)
if [ -z "$need" ]; then
    say "x86_64-w64-mingw32-gcc and Wine are installed"
    exit 0
fi
if [ "$(id -u)" != 0 ]; then
    say "missing:$need; not root, so not installing them (the win64 tests will skip)." \
        "To install: sudo apt-get install -y$need"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    say "missing:$need; there is no apt-get here (the win64 tests will skip)"
    exit 0
fi

install() {
    # wait for another apt or dpkg run (an installation may already be under way)
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        -o DPkg::Lock::Timeout=900 "$@"
}

say "installing$need"
# shellcheck disable=SC2086 # $need is a list of package names
if ! install $need; then
    say "apt-get install failed; updating the package lists and trying once more"
    apt-get update -q -o DPkg::Lock::Timeout=900 || true
    # shellcheck disable=SC2086
    install $need || true
fi

need=$(missing)
if [ -n "$need" ]; then
    say "still missing:$need after apt-get (the win64 tests will skip)"
else
    say "x86_64-w64-mingw32-gcc and Wine are installed"
fi
exit 0
