#!/usr/bin/env bash
# Install skelfuse under $DESTDIR (default /): the venv in /opt/skelfuse, the config in
# /etc/skelfuse (a changed one is never overwritten), the unit, udev rule and sysusers entry.
# Enables the unit only when installing into the running system (DESTDIR empty or /).
# KEYS=DIR (a folder of `skelfuse keys init`): also IDENTITY's keys (default fusion) into
# /etc/skelfuse/keys, root's and 0600, and a unit drop-in that hands them to the service.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
dest="${DESTDIR:-}"
prefix="$dest/opt/skelfuse"
echo "[install] 1/5 venv in $prefix, from the lock (deploy/lock/run-linux-$(uname -m).txt)"
bash "$here/deploy/venv.sh" "$prefix" run
echo "[install] 2/5 config in $dest/etc/skelfuse"
install -d "$dest/etc/skelfuse"
if [ -e "$dest/etc/skelfuse/skelfuse.toml" ] && ! cmp -s "$here/config/skelfuse.toml" "$dest/etc/skelfuse/skelfuse.toml"; then
  echo "[install]     kept the changed $dest/etc/skelfuse/skelfuse.toml; the new one is skelfuse.toml.new"
  install -m 0644 "$here/config/skelfuse.toml" "$dest/etc/skelfuse/skelfuse.toml.new"
else
  install -m 0644 "$here/config/skelfuse.toml" "$dest/etc/skelfuse/skelfuse.toml"
fi
echo "[install] 3/5 unit, udev rule, sysusers entry"
install -D -m 0644 "$here/deploy/skelfuse.service" "$dest/etc/systemd/system/skelfuse.service"
install -D -m 0644 "$here/deploy/99-skelfuse-oak.rules" "$dest/etc/udev/rules.d/99-skelfuse-oak.rules"
install -D -m 0644 "$here/deploy/99-skelfuse-pm-qos.rules" "$dest/etc/udev/rules.d/99-skelfuse-pm-qos.rules"
install -D -m 0644 "$here/deploy/skelfuse.sysusers" "$dest/usr/lib/sysusers.d/skelfuse.conf"
install -D -m 0644 "$here/README.md" "$prefix/share/doc/README.md"
if ls "$here"/models/build/*.onnx >/dev/null 2>&1; then
  install -d "$prefix/share/models"
  install -m 0644 "$here"/models/build/*.onnx "$here"/models/build/check.json "$prefix/share/models/"
  echo "[install]     pose models in $prefix/share/models"
else
  echo "[install]     no built pose models (make models): host pose will not start"
fi
if [ -n "${KEYS:-}" ]; then
  echo "[install]     keys of ${IDENTITY:-fusion} from $KEYS"
  "$prefix/bin/skelfuse" keys install "$KEYS" --identity "${IDENTITY:-fusion}" \
    --to /etc/skelfuse/keys --root "${dest:-/}"
fi
if [ -z "$dest" ] || [ "$dest" = "/" ]; then
  echo "[install] 4/5 user and udev"
  systemd-sysusers /usr/lib/sysusers.d/skelfuse.conf
  udevadm control --reload-rules || true
  udevadm trigger --subsystem-match=misc --sysname-match=cpu_dma_latency || true
  echo "[install] 5/5 enable the unit"
  systemctl daemon-reload
  systemctl enable skelfuse.service
else
  echo "[install] 4/5, 5/5 skipped: DESTDIR=$dest is not the running system"
fi
