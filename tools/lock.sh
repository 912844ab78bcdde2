#!/usr/bin/env bash
# `make lock`: resolve pyproject.toml's dependencies into deploy/lock/ with uv, at exact
# versions with sha256 hashes, for CPython 3.11 (3.11.2, Debian 12's, and later) on linux
# x86_64 and aarch64 (glibc 2.36, Debian 12). Pins already in a lock are kept where
# pyproject.toml still allows them;
# UPGRADE=1 takes the newest versions allowed instead.
#
#   constraints.txt         bounds the resolver needs beyond pyproject.toml (kept by hand)
#   build.txt               pip, setuptools, wheel (pure Python, every platform)
#   dev-linux-MACHINE.txt   the daemon, the dev tools and the model builders (make setup)
#   run-linux-MACHINE.txt   the daemon only, at the dev lock's versions (make install)
#
# Then it checks that every pin but systemd-python (source only, built on the box) has a
# CPython 3.11 wheel for each machine at glibc 2.36 or older, by downloading the lock
# with pip for that platform (about 700 MB, from pip's cache after the first time).
# Needs the set-up's system packages (systemd-python's metadata is built from source).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
out=deploy/lock
# uv at the version the lock pins (from .venv, or a venv of its own under build/), so the
# lock can be remade even when .venv cannot be (pyproject.toml asks for what the lock lacks).
tools=.venv
if [ ! -x .venv/bin/uv ]; then
  tools=build/lock-venv
  if [ ! -x "$tools/bin/uv" ]; then
    echo "[lock] uv into build/lock-venv, at the version and hashes of $out/dev-linux-$(uname -m).txt"
    "${PYTHON:-python3}" -m venv build/lock-venv
    awk '/^uv==/ {on = 1; print; next} on && /^ +--hash/ {print; next} {on = 0}' \
      "$out/dev-linux-$(uname -m).txt" >build/lock-venv/uv.txt
    build/lock-venv/bin/pip install -q --require-hashes --no-deps -r build/lock-venv/uv.txt
  fi
fi
uv="${UV:-$tools/bin/uv}"
upgrade=()
[ "${UPGRADE:-0}" = 1 ] && upgrade=(--upgrade)
common=(-c deploy/lock/constraints.txt --python-version 3.11.2 --generate-hashes --no-header --quiet "${upgrade[@]}")
mkdir -p "$out"

# uv builds systemd-python's sdist to read its metadata: with build.txt's pins and hashes
# (without them its isolated build would take the newest setuptools, unpinned).
build_pinned=(--build-constraints "$out/build.txt" --require-build-hashes)

say() { echo "[lock] $*"; }
say "1/4 build.txt"
"$uv" pip compile --group build --python-platform x86_64-manylinux_2_36 "${common[@]}" \
  -o "$out/build.txt"
for machine in x86_64 aarch64; do
  say "2/4 dev-linux-$machine.txt"
  "$uv" pip compile pyproject.toml --extra dev --extra models --group build \
    -c "$out/build.txt" "${build_pinned[@]}" --python-platform "$machine-manylinux_2_36" "${common[@]}" \
    -o "$out/dev-linux-$machine.txt"
  say "3/4 run-linux-$machine.txt"
  "$uv" pip compile pyproject.toml --group build -c "$out/dev-linux-$machine.txt" \
    "${build_pinned[@]}" --python-platform "$machine-manylinux_2_36" "${common[@]}" \
    -o "$out/run-linux-$machine.txt"
done

wheels="$(mktemp -d)"
trap 'rm -rf "$wheels"' EXIT
for machine in x86_64 aarch64; do
  say "4/4 a cp311 wheel of every pin for linux $machine (glibc <= 2.36)"
  platforms=(--platform "linux_$machine" --platform "manylinux2014_$machine")
  for minor in $(seq 17 36); do platforms+=(--platform "manylinux_2_${minor}_$machine"); done
  awk '/^systemd-python==/ {skip = 1; next} skip && /^ / {next} {skip = 0; print}' \
    "$out/dev-linux-$machine.txt" >"$wheels/lock.txt"
  "$tools/bin/pip" download -q --disable-pip-version-check --no-deps --only-binary=:all: \
    "${platforms[@]}" --python-version 3.11 --implementation cp \
    --abi cp311 --abi abi3 --abi none --require-hashes -r "$wheels/lock.txt" \
    -d "$wheels/$machine" >/dev/null \
    || { echo "[lock] a pin has no wheel for linux $machine (pip says why above)" >&2; exit 1; }
done
say "done: git diff $out shows what moved"
