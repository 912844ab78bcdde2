#!/usr/bin/env bash
# Remove what install.sh put under $DESTDIR; the config in /etc/skelfuse is kept.
set -euo pipefail
dest="${DESTDIR:-}"
if [ -z "$dest" ] || [ "$dest" = "/" ]; then
  systemctl disable --now skelfuse.service || true
fi
rm -rf "$dest/etc/systemd/system/skelfuse.service.d"
rm -f "$dest/etc/systemd/system/skelfuse.service" "$dest/etc/udev/rules.d/99-skelfuse-oak.rules" \
      "$dest/etc/udev/rules.d/99-skelfuse-pm-qos.rules" \
      "$dest/usr/lib/sysusers.d/skelfuse.conf"
rm -rf "$dest/opt/skelfuse"
if [ -z "$dest" ] || [ "$dest" = "/" ]; then
  systemctl daemon-reload || true
fi
echo "[uninstall] done; $dest/etc/skelfuse kept"
