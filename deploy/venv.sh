#!/usr/bin/env bash
# The one way skelfuse gets its Python environment: a venv installed from the lock in
# deploy/lock/ (exact versions, every file checked against its sha256), never from a
# resolver. `make setup` and `make install` both call it.
#
#   deploy/venv.sh DIR dev         every dependency (dev tools, model builders), skelfuse editable
#   deploy/venv.sh DIR run         the daemon's dependencies only, skelfuse as a package
#   deploy/venv.sh --check         check this machine only (exit 0 when it can install)
#   deploy/venv.sh --missing-debs  print the Debian packages this machine lacks (for .ci/run)
#
# Before anything is installed it checks the machine: the platform and Python the lock
# covers, and the system packages the one source-built dependency (systemd-python) needs.
# What is missing is named with the command that installs it; exit 2 (no install tried).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
lock="$here/deploy/lock"
python="${PYTHON:-python3}"

# The lock's coverage; tools/lock.sh writes the locks for exactly these.
LOCK_PYTHON="3.11.2"
LOCK_MACHINES="x86_64 aarch64"
LOCK_GLIBC="2.36"

die() { echo "skelfuse setup: $*" >&2; exit 2; }

# Nothing when the lock covers this machine's kernel, else a refusal that names it.
platform_problem() {
  local os machine
  os="$(uname -s)"
  machine="$(uname -m)"
  if [ "$os" != "Linux" ]; then
    echo "the lock covers Linux only ($LOCK_MACHINES); this machine runs $os $machine"
    return
  fi
  case " $LOCK_MACHINES " in
    *" $machine "*) ;;
    *) echo "the lock covers linux $LOCK_MACHINES; this machine is linux $machine (no lock, no unpinned install)";;
  esac
}

# Nothing when the interpreter is one the lock is for (CPython 3.11.2+, 64-bit, on
# glibc 2.36+, for the kernel's machine), else why not.
python_problem() {
  "$python" - "$LOCK_PYTHON" "$LOCK_GLIBC" "$(uname -m)" <<'PY' 2>&1 || echo "$python does not run"
import platform
import struct
import sys

want_python, want_glibc, machine = sys.argv[1], sys.argv[2], sys.argv[3]
have = sys.version_info[:3]
major, minor, micro = (int(x) for x in want_python.split("."))
name, version = platform.libc_ver()
libc = tuple(int(x) for x in version.split(".") if x.isdigit())
if sys.implementation.name != "cpython":
    print(f"the lock is for CPython; {sys.executable} is {sys.implementation.name}")
elif have[:2] != (major, minor) or have[2] < micro:
    seen = ".".join(map(str, have))
    print(
        f"the lock is for CPython {major}.{minor} ({want_python} or later); {sys.executable} is"
        f" {seen} (Debian 12's python3 is 3.11.2; elsewhere install 3.11 and pass PYTHON=python3.11)"
    )
elif struct.calcsize("P") != 8:
    print(
        f"the lock is for 64-bit Python on linux {machine}; {sys.executable} is 32-bit"
        " (a 32-bit userland, armv7l or i686, which the lock does not cover)"
    )
elif name != "glibc" or libc < tuple(int(x) for x in want_glibc.split(".")):
    seen = f"{name} {version}".strip() or "an unknown C library"
    print(f"the lock's wheels need glibc {want_glibc} or later (Debian 12); {sys.executable} runs on {seen}")
PY
}

# One line per missing system package: "DEBIAN-PACKAGE what it is needed for".
missing_debs() {
  command -v "$python" >/dev/null 2>&1 || echo "python3 the interpreter ($python is not on PATH)"
  "$python" -c 'import ensurepip, venv' 2>/dev/null \
    || echo "python3-venv the venv module with ensurepip, to make the environment"
  "$python" -c 'import os, sysconfig, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' 2>/dev/null \
    || echo "python3-dev Python.h, to build systemd-python (journald logging)"
  command -v gcc >/dev/null 2>&1 || echo "gcc the C compiler, to build systemd-python"
  command -v make >/dev/null 2>&1 || echo "make to run make setup, make test and make install"
  command -v pkg-config >/dev/null 2>&1 || echo "pkg-config to find libsystemd when building systemd-python"
  { command -v pkg-config >/dev/null 2>&1 && pkg-config --exists libsystemd; } \
    || echo "libsystemd-dev libsystemd's headers, to build systemd-python"
}

check_machine() {
  local problem missing how
  problem="$(platform_problem)"
  [ -z "$problem" ] || die "$problem"
  if ! "$python" -c 'import sys' >/dev/null 2>&1; then
    if [ "$python" != python3 ] || command -v python3 >/dev/null 2>&1; then
      die "$python does not run here (PYTHON names the interpreter; the lock is for CPython 3.11, Debian 12's python3)"
    fi
  fi
  missing="$(missing_debs)"
  if [ -n "$missing" ]; then
    how="apt-get update && apt-get install -y $(echo "$missing" | cut -d' ' -f1 | paste -sd' ')"
    if [ "$(id -u)" != 0 ]; then
      if command -v sudo >/dev/null 2>&1; then
        how="${how//apt-get/sudo apt-get}"
      else
        how="as root: $how"
      fi
    fi
    {
      echo "skelfuse setup: this machine lacks system packages:"
      echo "$missing" | sed 's/^\([^ ]*\) /  \1: /'
      echo "install them with:"
      echo "  $how"
    } >&2
    exit 2
  fi
  problem="$(python_problem)"
  [ -z "$problem" ] || die "$problem"
}

# What in the venv DIR differs from the lock files given and from the interpreter
# ($python); nothing when it is exactly them.
differs_from_lock() {
  "$1/bin/python" - "$("$python" -c 'import sys; print(sys.base_prefix, sys.version)')" "${@:2}" <<'PY'
import re
import sys
from importlib import metadata


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


out = []
interpreter = f"{sys.base_prefix} {sys.version}"
if interpreter != sys.argv[1]:
    out.append(f"made with {interpreter.splitlines()[0]}, not {sys.argv[1].splitlines()[0]}")
want = {}
for path in sys.argv[2:]:
    for line in open(path):
        m = re.match(r"^([A-Za-z0-9._-]+)==([^ \\;]+)", line)
        if m:
            want[norm(m.group(1))] = m.group(2)
have = {norm(d.metadata["Name"]): d.version for d in metadata.distributions()}
have.pop("skelfuse", None)
out += [f"{n} missing" for n in sorted(set(want) - set(have))]
out += [f"{n} {have[n]} (the lock: {want[n]})" for n in sorted(set(want) & set(have)) if have[n] != want[n]]
out += [f"{n} {have[n]} not in the lock" for n in sorted(set(have) - set(want))]
print(", ".join(out[:6]) + (f" and {len(out) - 6} more" if len(out) > 6 else ""))
PY
}

# (Each step ends it on failure by hand: errexit does not hold in the `if` that calls it.)
make_venv() {
  echo "[venv] 1/4 $dir with $("$python" --version)"
  "$python" -m venv "$dir" || return 1
  echo "[venv] 2/4 pip, setuptools, wheel from deploy/lock/build.txt"
  "$dir/bin/pip" install -q --disable-pip-version-check --require-hashes --no-deps \
    -r "$lock/build.txt" || return 1
  # No build isolation: a source build (systemd-python) uses the pinned setuptools above
  # instead of fetching an unpinned one; nothing else may build from source, so a missing
  # wheel fails at once by name. Hashes are required, so does a dependency the lock lacks.
  echo "[venv] 3/4 dependencies from deploy/lock/$(basename "$requirements")"
  "$dir/bin/pip" install -q --disable-pip-version-check --require-hashes --no-build-isolation \
    --only-binary=:all: --no-binary=systemd-python -r "$requirements" || return 1
}

case "${1:-}" in
  --check) check_machine; exit 0 ;;
  --missing-debs) missing_debs | cut -d' ' -f1; exit 0 ;;
  ""|-h|--help) sed -n '2,14p' "$0"; exit 2 ;;
esac
dir="$1"
kind="${2:-}"
case "$kind" in
  dev|run) ;;
  *) die "the second argument is dev or run, not '${kind}'" ;;
esac
check_machine
requirements="$lock/$kind-linux-$(uname -m).txt"
[ -f "$requirements" ] || die "no lock file $requirements (make lock writes it)"

# A venv whose packages and interpreter are exactly the lock's is kept (an install over an
# install only replaces skelfuse); any other is made anew, the old one kept aside until the
# new one is whole (a failed install leaves the old one in place).
reuse=no
if [ -e "$dir" ]; then
  differs="$(differs_from_lock "$dir" "$lock/build.txt" "$requirements" 2>/dev/null)" \
    || differs="its packages could not be read"
  if [ -z "$differs" ]; then
    reuse=yes
    echo "[venv] 1-3/4 $dir is already the lock's ($(basename "$requirements"))"
  else
    echo "[venv] $dir differs from the lock ($differs): made anew"
  fi
fi
if [ "$reuse" = no ]; then
  aside=""
  if [ -e "$dir" ]; then
    aside="$dir.previous"
    rm -rf "$aside"
    mv "$dir" "$aside"
  fi
  if ! make_venv; then
    rm -rf "$dir"
    [ -z "$aside" ] || mv "$aside" "$dir"
    die "the install into $dir failed (pip says why above)${aside:+; the previous one is back in place}"
  fi
  [ -z "$aside" ] || rm -rf "$aside"
fi

echo "[venv] 4/4 skelfuse"
if [ "$kind" = dev ]; then
  "$dir/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation -e "$here"
else
  # From a copy, so that the build leaves nothing (build/, *.egg-info) in the source tree.
  copy="$(mktemp -d)"
  trap 'rm -rf "$copy"' EXIT
  cp -r "$here/pyproject.toml" "$here/README.md" "$here/daemon" "$copy/"
  rm -rf "$copy"/daemon/*.egg-info
  "$dir/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation "$copy"
fi
# pip check, less its one false alarm: depthai's WHEEL file has a blank line before its
# tags, so pip reads no tags and calls it "not supported on this platform" (pip install
# chose that wheel by its file name, which is right).
broken="$("$dir/bin/pip" check --disable-pip-version-check \
  | grep -v '^depthai [0-9.]* is not supported on this platform$' \
  | grep -v '^No broken requirements found.$' || true)"
[ -z "$broken" ] || die "$dir is not consistent (pyproject.toml changed since the lock? make lock):
$broken"
