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
LOCK_PYTHON="3.11"
LOCK_MACHINES="x86_64 aarch64"
LOCK_GLIBC_MINOR=36

die() { echo "skelfuse setup: $*" >&2; exit 2; }

# Nothing when the lock covers this machine, else a refusal that names it.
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

python_problem() {
  local version
  if ! version="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>&1)"; then
    echo "$python does not run: $version"
    return
  fi
  if [ "$version" != "$LOCK_PYTHON" ]; then
    echo "the lock is for CPython $LOCK_PYTHON; $python is $version (Debian 12's python3 is 3.11; elsewhere install 3.11 and pass PYTHON=python3.11)"
    return
  fi
  "$python" - "$LOCK_GLIBC_MINOR" <<'PY'
import platform
import sys

name, version = platform.libc_ver()
minor = int(sys.argv[1])
parts = tuple(int(x) for x in version.split(".") if x.isdigit())
if name != "glibc" or parts < (2, minor):
    seen = f"{name} {version}".strip() or "an unknown C library"
    print(f"the lock's wheels need glibc 2.{minor} or later (Debian 12); {sys.executable} runs on {seen}")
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
  local problem missing sudo=""
  problem="$(platform_problem)"
  [ -z "$problem" ] || die "$problem"
  missing="$(missing_debs)"
  if [ -n "$missing" ]; then
    {
      echo "skelfuse setup: this machine lacks system packages:"
      echo "$missing" | sed 's/^\([^ ]*\) /  \1: /'
      [ "$(id -u)" = 0 ] || sudo="sudo "
      echo "install them with:"
      echo "  ${sudo}apt-get update && ${sudo}apt-get install -y $(echo "$missing" | cut -d' ' -f1 | paste -sd' ')"
    } >&2
    exit 2
  fi
  problem="$(python_problem)"
  [ -z "$problem" ] || die "$problem"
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

# What the venv was made from: this script, the lock files and the interpreter. A venv made from the
# same is kept (an install over an install only replaces skelfuse); any other is made anew.
made_from="$(cat "$0" "$lock/build.txt" "$requirements" | sha256sum | cut -d' ' -f1) $("$python" -c 'import sys; print(sys.version)' | head -1)"
if [ -f "$dir/.skelfuse-lock" ] && [ "$(cat "$dir/.skelfuse-lock")" = "$made_from" ]; then
  echo "[venv] 1-3/4 $dir is already the lock's ($(basename "$requirements"))"
else
  echo "[venv] 1/4 $dir with $("$python" --version)"
  "$python" -m venv --clear "$dir"
  echo "[venv] 2/4 pip, setuptools, wheel from deploy/lock/build.txt"
  "$dir/bin/pip" install -q --disable-pip-version-check --require-hashes --no-deps \
    -r "$lock/build.txt"
  # No build isolation: a source build (systemd-python) uses the pinned setuptools above
  # instead of fetching an unpinned one. Hashes are required, so a dependency the lock
  # lacks fails here by name.
  echo "[venv] 3/4 dependencies from deploy/lock/$(basename "$requirements")"
  "$dir/bin/pip" install -q --disable-pip-version-check --require-hashes --no-build-isolation \
    -r "$requirements"
  echo "$made_from" >"$dir/.skelfuse-lock"
fi
echo "[venv] 4/4 skelfuse"
if [ "$kind" = dev ]; then
  "$dir/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation -e "$here"
else
  "$dir/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation "$here"
fi
# pip check, less its one false alarm: depthai's WHEEL file has a blank line before its
# tags, so pip reads no tags and calls it "not supported on this platform" (pip install
# chose that wheel by its file name, which is right).
broken="$("$dir/bin/pip" check --disable-pip-version-check \
  | grep -v '^depthai [0-9.]* is not supported on this platform$' \
  | grep -v '^No broken requirements found.$' || true)"
[ -z "$broken" ] || die "$dir is not consistent (pyproject.toml changed since the lock? make lock):
$broken"
