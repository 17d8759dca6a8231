"""Provenance: versions from the packages themselves, the commit from git, the lock's coverage."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from slungenv import provenance as prov
from slungenv.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_versions_are_the_imported_modules_own():
    import gymnasium
    import mujoco
    import numpy
    import osqp
    import stable_baselines3
    import torch

    v = prov.versions()
    assert v["numpy"] == numpy.__version__
    assert v["mujoco"] == mujoco.__version__
    assert v["gymnasium"] == gymnasium.__version__
    assert v["stable_baselines3"] == stable_baselines3.__version__
    assert v["osqp"] == osqp.__version__
    assert v["torch"] == str(torch.__version__)
    assert prov.installed_version("no-such-distribution-xyz") is None


def test_record_has_every_required_field():
    p = prov.provenance()
    for key in ("python", "numpy", "mujoco", "torch", "stable_baselines3", "gymnasium", "osqp"):
        assert p["versions"][key], key
    assert isinstance(p["cpu"], str) and p["cpu"]
    assert set(p["git"]) == {"commit", "dirty"}


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(cwd), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def test_commit_and_dirty_flag_follow_git(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / ".gitignore").write_text("runs/\n")
    (repo / "a.py").write_text("x = 1\n")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    monkeypatch.setattr(prov, "ROOT", repo.resolve())
    assert prov.git_state() == {"commit": _git(repo, "rev-parse", "HEAD"), "dirty": False}
    (repo / "runs").mkdir()
    (repo / "runs" / "out.json").write_text("{}")  # ignored output: still clean
    assert prov.git_state()["dirty"] is False
    (repo / "b.py").write_text("y = 2\n")  # untracked source
    assert prov.git_state()["dirty"] is True
    (repo / "b.py").unlink()
    (repo / "a.py").write_text("x = 2\n")  # modified tracked file
    assert prov.git_state()["dirty"] is True
    monkeypatch.setattr(prov, "ROOT", tmp_path.resolve())  # not the top of a checkout
    assert prov.git_state() == {"commit": None, "dirty": None}


def test_lock_status_reports_each_difference(tmp_path):
    import numpy

    lock = tmp_path / "lock.txt"
    lock.write_text(
        "# comment\n"
        f"NumPy=={numpy.__version__}\n"
        "PyYAML==0.0.1  # wrong on purpose\n"
        "no_such_distribution_xyz==1.0\n"
    )
    status = prov.lock_status(lock)
    assert status["matches"] is False
    assert status["differ"] == {
        "pyyaml": ["0.0.1", metadata.version("PyYAML")],
        "no-such-distribution-xyz": ["1.0", None],
    }
    lock.write_text(f"numpy=={numpy.__version__}\n")
    assert prov.lock_status(lock) == {"lock": str(lock), "matches": True, "differ": {}}
    # A public pin matches a local build (PEP 440), a local pin only itself.
    have = metadata.version("PyYAML")
    lock.write_text(f"pyyaml=={have}\n")
    assert prov.lock_status(lock)["matches"] is True
    lock.write_text(f"pyyaml=={have}+cpu\n")
    assert prov.lock_status(lock)["differ"] == {"pyyaml": [f"{have}+cpu", have]}
    assert prov.lock_status(tmp_path / "none.txt")["matches"] is None
    lock.write_text("numpy>=1\n")
    with pytest.raises(ValueError, match="lock.txt:1: expected NAME==VERSION"):
        prov.read_lock(lock)


def _closure(extras: set[str]) -> set[str]:
    """Every distribution slungenv[extras] needs, from the installed packages' metadata."""
    seen: set[str] = set()
    todo = [("slungenv", extras)]
    while todo:
        name, ex = todo.pop()
        for text in metadata.requires(name) or []:
            req = Requirement(text)
            envs = [{"extra": e} for e in ex] or [{"extra": ""}]
            if req.marker is not None and not any(req.marker.evaluate(e) for e in envs):
                continue
            key = prov.canonical(req.name)
            if key not in seen:
                seen.add(key)
                todo.append((key, set(req.extras)))
    return seen


def test_lock_pins_every_package_the_project_needs_at_one_version():
    pins = prov.read_lock()
    needed = _closure({"rl", "dev"})
    assert needed - set(pins) == set(), "run `make lock`"
    assert {"numpy", "mujoco", "torch", "stable-baselines3", "gymnasium", "osqp"} <= set(pins)
    assert pins["torch"] == "2.13.0"  # matches the CPU wheel on disk (constraints.txt)
    assert all("+" not in v for v in pins.values())  # no index serves local labels
    lines = [ln for ln in prov.LOCK.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == len(pins)  # one line a package, no duplicates


def test_info_prints_provenance_and_the_lock_verdict(capsys, monkeypatch, tmp_path):
    import numpy

    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert f"numpy              {numpy.__version__}" in out
    assert prov.cpu_model() in out and "lock" in out
    bad = tmp_path / "lock.txt"
    bad.write_text("numpy==0.0.1\n")
    monkeypatch.setattr(prov, "LOCK", bad)
    assert main(["info", "--check-lock"]) == 1
    captured = capsys.readouterr()
    assert (
        "DIFFER" in captured.out
        and f"numpy: locked 0.0.1, installed {numpy.__version__}" in captured.err
    )
    assert main(["info"]) == 0
    assert "DIFFERS" in capsys.readouterr().out
