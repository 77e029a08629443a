"""The lock files agree with pyproject.toml: every requirement of the base and the dev extra
(and of the train extra, in its lock) is pinned there, at a version its range allows, with
hashes, so `make test` cannot install something the ranges exclude or miss a new dependency
that was added without `make lock`."""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.markers import Marker, default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9_.\-]+)==(\S+?)(?:\s*;\s*(.+?))?\s*\\?$")


def _pins(lock: Path, python: str) -> dict[str, Version]:
    """The versions ``lock`` installs on ``python`` (markers evaluated for Linux)."""
    env = {key: str(value) for key, value in default_environment().items()}
    env["python_version"] = env["python_full_version"] = python
    env["sys_platform"], env["platform_system"] = "linux", "Linux"
    pins: dict[str, Version] = {}
    lines = lock.read_text().splitlines()
    for number, line in enumerate(lines):
        match = PIN.match(line)
        if match is None:
            continue
        name, version, marker = match.groups()
        assert "--hash=sha256:" in lines[number + 1], f"{lock.name}:{number + 1}: {name} unhashed"
        if marker is None or Marker(marker).evaluate(env):
            pins[canonicalize_name(name)] = Version(version)
    return pins


def _requirements(*extras: str) -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    listed = list(project["dependencies"])
    for extra in extras:
        listed += project["optional-dependencies"][extra]
    return [Requirement(text) for text in listed]


def _unmet(lock: Path, python: str, *extras: str) -> list[str]:
    pins = _pins(lock, python)
    env = {"python_version": python, "python_full_version": python, "extra": ""}
    unmet = []
    for req in _requirements(*extras):
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        pinned = pins.get(canonicalize_name(req.name))
        if pinned is None:
            unmet.append(f"{req}: not in {lock.name}")
        elif not req.specifier.contains(pinned, prereleases=True):
            unmet.append(f"{req}: {lock.name} pins {pinned}")
    return unmet


@pytest.mark.parametrize("python", ["3.11", "3.12", "3.13"])
def test_the_dev_lock_pins_every_requirement_within_its_range(python: str) -> None:
    unmet = _unmet(ROOT / "requirements" / "dev.lock", python, "dev")
    assert not unmet, "run `make lock`: " + "; ".join(unmet)


def test_the_train_lock_pins_the_dev_set_and_torch() -> None:
    unmet = _unmet(ROOT / "requirements" / "train.lock", "3.11", "dev", "train")
    assert not unmet, "run `make lock`: " + "; ".join(unmet)
    dev, train = (_pins(ROOT / "requirements" / n, "3.11") for n in ("dev.lock", "train.lock"))
    differ = {n: (v, train[n]) for n, v in dev.items() if n in train and train[n] != v}
    assert not differ, f"train.lock moves the dev set: {differ}"


def test_a_requirement_missing_from_the_lock_is_found(tmp_path: Path) -> None:
    lock = tmp_path / "dev.lock"
    text = (ROOT / "requirements" / "dev.lock").read_text()
    lock.write_text(re.sub(r"(?m)^numpy==.*\n(    .*\n)*", "", text))
    assert any(u.startswith("numpy") for u in _unmet(lock, "3.11", "dev"))


def test_this_interpreter_is_supported() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    running = ".".join(map(str, sys.version_info[:3]))
    assert Requirement(f"python{project['requires-python']}").specifier.contains(running)
