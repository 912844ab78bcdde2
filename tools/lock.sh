#!/usr/bin/env bash
# `make lock`: resolve pyproject.toml's dependencies into deploy/lock/ with uv, at exact
# versions with sha256 hashes, for CPython 3.11 (3.11.2, Debian 12's, and later) on linux x86_64 and aarch64 (glibc 2.36,
# Debian 12). Pins already in a lock are kept where pyproject.toml still allows them;
# UPGRADE=1 takes the newest versions allowed instead.
#
#   constraints.txt         bounds the resolver needs beyond pyproject.toml (kept by hand)
#   build.txt               pip, setuptools, wheel (pure Python, every platform)
#   dev-linux-MACHINE.txt   the daemon, the dev tools and the model builders (make setup)
#   run-linux-MACHINE.txt   the daemon only, at the dev lock's versions (make install)
#
# Needs the set-up's system packages (systemd-python's metadata is built from source).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
out=deploy/lock
# uv at the version the lock pins (from .venv, or a venv of its own under build/), so the
# lock can be remade even when .venv cannot be (pyproject.toml asks for what the lock lacks).
uv="${UV:-}"
if [ -z "$uv" ] && [ -x .venv/bin/uv ]; then
  uv=.venv/bin/uv
elif [ -z "$uv" ]; then
  uv=build/lock-venv/bin/uv
  if [ ! -x "$uv" ]; then
    echo "[lock] uv into build/lock-venv, at the version and hashes of $out/dev-linux-$(uname -m).txt"
    "${PYTHON:-python3}" -m venv build/lock-venv
    awk '/^uv==/ {on = 1; print; next} on && /^ +--hash/ {print; next} {on = 0}' \
      "$out/dev-linux-$(uname -m).txt" >build/lock-venv/uv.txt
    build/lock-venv/bin/pip install -q --require-hashes --no-deps -r build/lock-venv/uv.txt
  fi
fi
upgrade=()
[ "${UPGRADE:-0}" = 1 ] && upgrade=(--upgrade)
common=(-c deploy/lock/constraints.txt --python-version 3.11.2 --generate-hashes --no-header --quiet "${upgrade[@]}")
mkdir -p "$out"

say() { echo "[lock] $*"; }
say "1/3 build.txt"
"$uv" pip compile --group build --python-platform x86_64-manylinux_2_36 "${common[@]}" \
  -o "$out/build.txt"
for machine in x86_64 aarch64; do
  say "2/3 dev-linux-$machine.txt"
  "$uv" pip compile pyproject.toml --extra dev --extra models --group build \
    -c "$out/build.txt" --python-platform "$machine-manylinux_2_36" "${common[@]}" \
    -o "$out/dev-linux-$machine.txt"
  say "3/3 run-linux-$machine.txt"
  "$uv" pip compile pyproject.toml --group build -c "$out/dev-linux-$machine.txt" \
    --python-platform "$machine-manylinux_2_36" "${common[@]}" \
    -o "$out/run-linux-$machine.txt"
done
say "done: git diff $out shows what moved"
