"""The service unit and the install into a scratch root (DESTDIR), never the machine itself."""

from __future__ import annotations

import glob
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from skelfuse import keys

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "deploy" / "skelfuse.service"


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    return subprocess.run(["systemd-analyze", *args], capture_output=True, text=True, timeout=60)


def make(target: str, root: Path, *variables: str) -> subprocess.CompletedProcess[str]:
    """``make -s TARGET DESTDIR=root [VAR=value ...]`` in the source tree."""
    return subprocess.run(
        ["make", "-s", target, f"DESTDIR={root}", *variables],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


def unit_with_existing_binary(tmp_path: Path) -> Path:
    """verify needs ExecStart to exist: point it at a binary that does."""
    unit = tmp_path / "skelfuse.service"
    unit.write_text(UNIT.read_text().replace("/opt/skelfuse/bin/skelfuse", "/bin/true"))
    return unit


def test_unit_verifies_and_is_hardened(tmp_path: Path):
    unit = unit_with_existing_binary(tmp_path)
    r = analyze("verify", str(unit))
    assert r.returncode == 0, r.stderr
    assert "skelfuse.service" not in r.stderr  # no complaint about our unit
    r = analyze("security", "--offline=true", "--threshold=20", str(unit))
    assert r.returncode == 0, r.stdout[-2000:]
    level = float(r.stdout.split("Overall exposure level for skelfuse.service:")[1].split()[0])
    assert level <= 2.0
    text = UNIT.read_text()
    assert "Type=notify" in text
    assert "WatchdogSec=" in text
    assert "PrivateDevices=yes" not in text
    assert "PrivateUsers=yes" not in text
    assert "DeviceAllow=char-usb_device rw" in text


def test_the_keys_drop_in_verifies_and_keeps_the_unit_hardened(tmp_path: Path):
    """``keys install`` (what ``make install KEYS=DIR`` runs): the unit with its drop-in
    still verifies and scores <= 2.0; the unit without it still starts without keys."""
    folder = tmp_path / "keys"
    keys.init("sim", folder, nodes={"box1": ["left"]})
    root = tmp_path / "root"
    keys.install(folder, "fusion", Path("/etc/skelfuse/keys"), root)
    drop_in = (root / keys.DROP_IN).read_text()
    assert drop_in.count("LoadCredential=") == 2
    unit = unit_with_existing_binary(tmp_path)
    merged = tmp_path / "merged" / "skelfuse.service"  # a drop-in is more lines of the unit
    merged.parent.mkdir()
    merged.write_text(unit.read_text() + "\n" + drop_in)
    r = analyze("verify", str(merged))
    assert r.returncode == 0, r.stderr
    assert "skelfuse.service" not in r.stderr
    r = analyze("security", "--offline=true", "--threshold=20", str(merged))
    level = float(r.stdout.split("Overall exposure level for skelfuse.service:")[1].split()[0])
    assert level <= 2.0
    assert "LoadCredential" not in UNIT.read_text()  # the shipped unit needs no keys


@pytest.mark.slow
def test_install_and_uninstall_into_a_scratch_root(tmp_path: Path):
    root = tmp_path / "root"
    folder = tmp_path / "keys"
    keys.init("sim", folder)
    r = make("install", root, f"KEYS={folder}")
    assert r.returncode == 0, r.stdout + r.stderr
    installed = root / "etc/skelfuse/keys"
    assert sorted(p.name for p in installed.iterdir()) == [
        "ca.pem",
        "command.key",
        "fusion.json5",
        "fusion.key",
        "fusion.pem",
    ]
    assert stat.S_IMODE((installed / "fusion.key").stat().st_mode) == 0o600
    assert (installed / "fusion.key").stat().st_uid == 0
    assert (root / keys.DROP_IN).is_file()
    assert "[install] 5/5" not in r.stdout or "skipped" in r.stdout
    exe = root / "opt/skelfuse/bin/skelfuse"
    assert exe.exists()
    assert "[venv] 3/4 dependencies from deploy/lock/run-linux-" in r.stdout
    pytest_there = list((root / "opt/skelfuse/lib").glob("python3*/site-packages/pytest"))
    assert not pytest_there  # the run lock: no dev tools in the service's venv
    assert (root / "etc/skelfuse/skelfuse.toml").read_text() == (
        ROOT / "config/skelfuse.toml"
    ).read_text()
    assert (root / "etc/systemd/system/skelfuse.service").exists()
    assert (
        'ATTRS{idVendor}=="03e7"' in (root / "etc/udev/rules.d/99-skelfuse-oak.rules").read_text()
    )
    assert (root / "usr/lib/sysusers.d/skelfuse.conf").exists()
    pm_qos = (root / "etc/udev/rules.d/99-skelfuse-pm-qos.rules").read_text()
    assert 'KERNEL=="cpu_dma_latency"' in pm_qos
    assert 'GROUP="skelfuse"' in pm_qos
    # the pose models go with it, where the unit's SKELFUSE_MODELS points
    models = root / "opt/skelfuse/share/models"
    assert (models / "pose_landmark_full.onnx").is_file()
    assert (models / "pose_detection.onnx").is_file()
    unit = (root / "etc/systemd/system/skelfuse.service").read_text()
    assert "Environment=SKELFUSE_MODELS=/opt/skelfuse/share/models" in unit
    assert "DeviceAllow=/dev/cpu_dma_latency rw" in unit
    r = subprocess.run(
        [str(exe), "check-config", str(root / "etc/skelfuse/skelfuse.toml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    # a changed config is never overwritten
    cfg = root / "etc/skelfuse/skelfuse.toml"
    cfg.write_text(cfg.read_text() + "\n# changed by the integrator\n")
    r = make("install", root)
    assert r.returncode == 0
    assert "is already the lock's" in r.stdout  # the same lock: only skelfuse is replaced
    assert "changed by the integrator" in cfg.read_text()
    assert (root / "etc/skelfuse/skelfuse.toml.new").exists()
    r = make("uninstall", root)
    assert r.returncode == 0, r.stderr
    assert not exe.exists()
    assert not (root / "etc/systemd/system/skelfuse.service").exists()
    assert not (root / keys.DROP_IN).exists()
    assert not list((root / "etc/udev/rules.d").glob("*skelfuse*"))
    assert (installed / "fusion.key").exists()  # the keys stay, as the config does
    assert cfg.exists()  # the integrator's config stays


# The machine check of deploy/venv.sh, which make setup and make install run first.

VENV_SH = ROOT / "deploy" / "venv.sh"


def venv_sh(
    *args: str, path: str, python: str = sys.executable
) -> subprocess.CompletedProcess[str]:
    env = {"PATH": path, "PYTHON": python, "HOME": os.environ.get("HOME", "/root")}
    return subprocess.run(
        ["/bin/bash", str(VENV_SH), *args], env=env, capture_output=True, text=True, timeout=60
    )


def bin_with(tmp_path: Path, *tools: str) -> Path:
    """A PATH folder holding only ``tools`` (links to this machine's own)."""
    folder = tmp_path / "bin"
    folder.mkdir(exist_ok=True)
    for tool in tools:
        found = shutil.which(tool)
        assert found, tool
        (folder / tool).symlink_to(found)
    return folder


def fake_machine(tmp_path: Path, machine: str) -> str:
    """A PATH whose ``uname`` answers ``machine`` (no such board can be had here)."""
    folder = tmp_path / "arch"
    folder.mkdir()
    uname = folder / "uname"
    uname.write_text(f'#!/bin/sh\n[ "$1" = -m ] && echo {machine} || echo Linux\n')
    uname.chmod(0o755)
    return f"{folder}:{os.environ['PATH']}"


def test_missing_system_packages_are_named_with_the_command_before_any_install(tmp_path: Path):
    """Without gcc, make and pkg-config on PATH (libsystemd cannot then be found either)."""
    path = bin_with(tmp_path, "dirname", "uname", "sed", "cut", "paste", "id", "grep")
    target = tmp_path / "venv"
    r = venv_sh(str(target), "dev", path=str(path))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "lacks system packages" in r.stderr
    assert "gcc: the C compiler" in r.stderr
    assert "pkg-config: " in r.stderr
    assert "libsystemd-dev: " in r.stderr
    assert "make: to run make setup" in r.stderr
    assert "apt-get install -y gcc make pkg-config libsystemd-dev" in r.stderr
    assert "python3-dev" not in r.stderr  # this Python has its headers
    assert not target.exists()  # nothing was tried
    r = venv_sh("--missing-debs", path=str(path))
    assert r.returncode == 0
    assert r.stdout.split() == ["gcc", "make", "pkg-config", "libsystemd-dev"]


def test_the_readme_names_every_system_package_the_check_can_ask_for(tmp_path: Path):
    """With no Python and no tools at all the check asks for all of them."""
    path = bin_with(tmp_path, "cut")
    r = venv_sh("--missing-debs", path=str(path), python=str(tmp_path / "no-python"))
    wanted = r.stdout.split()
    assert wanted == [
        "python3",
        "python3-venv",
        "python3-dev",
        "gcc",
        "make",
        "pkg-config",
        "libsystemd-dev",
    ]
    readme = (ROOT / "README.md").read_text()
    line = next(x for x in readme.splitlines() if "apt-get install -y" in x)
    assert line.split("apt-get install -y", 1)[1].split() == wanted


def test_a_platform_the_lock_does_not_cover_is_refused_by_setup_and_install(tmp_path: Path):
    path = fake_machine(tmp_path, "armv7l")
    target = tmp_path / "venv"
    r = venv_sh(str(target), "run", path=path)
    assert r.returncode == 2
    assert "this machine is linux armv7l" in r.stderr
    assert "no unpinned install" in r.stderr
    assert not target.exists()
    # make setup, in a copy of what it reads (so this tree's .venv is left alone)
    tree = tmp_path / "tree"
    for part in ("Makefile", "pyproject.toml", "deploy"):
        src = ROOT / part
        if src.is_dir():
            shutil.copytree(src, tree / part)
        else:
            tree.mkdir(exist_ok=True)
            shutil.copy(src, tree / part)
    env = {**os.environ, "PATH": path}
    r = subprocess.run(
        ["make", "-s", "setup"], cwd=tree, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode != 0
    assert "this machine is linux armv7l" in r.stderr
    assert not (tree / ".venv").exists()
    root = tmp_path / "root"
    r = subprocess.run(
        ["make", "-s", "install", f"DESTDIR={root}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0
    assert "this machine is linux armv7l" in r.stderr
    assert not (root / "opt/skelfuse").exists()


def test_a_python_the_lock_is_not_for_is_refused(tmp_path: Path):
    others = [
        p
        for v in ("3.12", "3.13", "3.10")
        for p in [*glob.glob(f"/root/.pyenv/versions/{v}*/bin/python{v}"), f"/usr/bin/python{v}"]
        if os.path.exists(p)
    ]
    if not others:
        pytest.skip("no Python other than 3.11 on this machine")
    r = venv_sh("--check", path=os.environ["PATH"], python=others[0])
    assert r.returncode == 2
    assert "the lock is for CPython 3.11" in r.stderr
    assert "PYTHON=python3.11" in r.stderr


def test_a_failed_install_puts_the_previous_venv_back(tmp_path: Path):
    """A lock whose hash does not match (here pip's own in build.txt) stops the install by
    name, and the venv that was there before is back as it was."""
    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "deploy", tree / "deploy")
    build = tree / "deploy" / "lock" / "build.txt"
    text = build.read_text()
    start = text.index("pip==")
    end = text.index("# via", start)
    build.write_text(
        text[:start]
        + re.sub(r"sha256:[0-9a-f]{8}", "sha256:00000000", text[start:end])
        + text[end:]
    )
    target = tmp_path / "venv"
    target.mkdir()
    (target / "the-old-one").write_text("still here")
    r = subprocess.run(
        ["/bin/bash", str(tree / "deploy" / "venv.sh"), str(target), "run"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "DO NOT MATCH THE HASHES" in r.stderr
    assert "the previous one is back in place" in r.stderr
    assert (target / "the-old-one").read_text() == "still here"
    assert not (tmp_path / "venv.previous").exists()
