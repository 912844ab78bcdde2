"""The lock in deploy/lock/: every dependency pinned once, with hashes, and in step with
pyproject.toml (a dependency added there without `make lock` fails here, not on CI's
fresh machine)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
LOCK = ROOT / "deploy" / "lock"
MACHINES = ("x86_64", "aarch64")
PIN = re.compile(r"^([A-Za-z0-9._-]+)==([^ \\;]+)(?:\s*;\s*([^\\]+?))?\s*\\?$")


def pins(path: Path) -> dict[str, tuple[str, int]]:
    """name -> (version, number of sha256 hashes) of a requirements file of uv's."""
    out: dict[str, tuple[str, int]] = {}
    name = ""
    for line in path.read_text().splitlines():
        m = PIN.match(line)
        if m:
            name = canonicalize_name(m.group(1))
            assert name not in out, f"{path.name}: {name} pinned twice"
            out[name] = (m.group(2), 0)
        elif line.strip().startswith("--hash=sha256:"):
            assert name, f"{path.name}: a hash before any pin"
            version, n = out[name]
            out[name] = (version, n + 1)
        elif line.strip() and not line.lstrip().startswith("#"):
            pytest.fail(f"{path.name}: a line that is neither a pin, a hash nor a comment: {line}")
    return out


def project() -> dict[str, list[Requirement]]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    extras = data["project"]["optional-dependencies"]
    return {
        "run": [Requirement(r) for r in data["project"]["dependencies"]],
        "dev": [Requirement(r) for r in [*extras["dev"], *extras["models"]]],
        "build": [Requirement(r) for r in data["dependency-groups"]["build"]],
    }


@pytest.mark.parametrize("machine", MACHINES)
def test_every_pin_is_exact_and_hashed(machine: str) -> None:
    for kind in ("dev", "run"):
        locked = pins(LOCK / f"{kind}-linux-{machine}.txt")
        assert locked
        unhashed = [n for n, (_, hashes) in locked.items() if hashes == 0]
        assert not unhashed, f"{kind}-linux-{machine}.txt: no hash for {unhashed}"
    build = pins(LOCK / "build.txt")
    assert {"pip", "setuptools", "wheel"} <= set(build)


@pytest.mark.parametrize("machine", MACHINES)
def test_the_lock_satisfies_pyproject(machine: str) -> None:
    """Each requirement of pyproject.toml is in the lock at a version it allows; the run
    lock is the dev lock's versions for the daemon's share; both start from build.txt's."""
    dev = pins(LOCK / f"dev-linux-{machine}.txt")
    run = pins(LOCK / f"run-linux-{machine}.txt")
    build = pins(LOCK / "build.txt")
    env = {"sys_platform": "linux", "platform_machine": machine, "python_version": "3.11"}
    wanted = project()
    for kind, locked, groups in (
        ("dev", dev, ("run", "dev", "build")),
        ("run", run, ("run", "build")),
    ):
        for group in groups:
            for req in wanted[group]:
                if req.marker is not None and not req.marker.evaluate(env):
                    continue
                name = canonicalize_name(req.name)
                assert name in locked, f"{kind}-linux-{machine}.txt lacks {req} (make lock)"
                version = locked[name][0]
                assert req.specifier.contains(version, prereleases=True), (
                    f"{kind}-linux-{machine}.txt has {name}=={version}, pyproject wants {req}"
                )
    for name, (version, _) in run.items():
        assert dev[name][0] == version, f"{name}: run {version}, dev {dev[name][0]}"
    for name, (version, _) in build.items():
        assert dev.get(name, (version, 0))[0] == version, f"{name}: build.txt and dev differ"
    # the tools that check the code are pinned, not ranged (a new mypy turned CI red)
    assert {"mypy", "ruff", "pytest", "uv"} <= set(dev)
    assert not {"mypy", "ruff", "pytest"} & set(run)
