"""Equivalence with the recorded trajectories (issue 15: "Equivalence comes first").

``tests/fixtures/record.py`` stored what the closed loop did before the rewrite (``fly`` on every
task x state source, the env in every obs x action mode, the vector env); its docstring says
what and how to re-record. Every fixture's call is re-run here with the current code (the same
runner functions, imported from the script, so the call has one definition) and every recorded
array must match to ``rtol=1e-9, atol=1e-9 * max|recorded|`` with the recorded dtype (float32
observations: plus one float32 ulp, see :func:`assert_close`; bools, ints, strings, lengths,
terminated/truncated and crash reasons exactly; metrics per value with the same tolerance).

The 1e-9 holds on the machine that recorded the fixtures (the one a rewrite is checked on): on
another CPU, or with other float kernels, the closed loop amplifies last-bit differences
(:func:`machine_difference`). There every fixture is compared to ``CROSS_MACHINE_MARGIN`` times
the spread measured under emulated kernels (``tests/fixtures/cpu_spread.py``, its result
``trajectories/cpu_spread.json``; at least ``CROSS_MACHINE_FLOOR``), a check for gross changes,
not for equivalence.

Image fixtures depend on the OpenGL renderer: the pixel-dependent parts
(:func:`record.pixel_free`) are compared only where :func:`record.renderer_fingerprint` matches
the recording's (GL strings, MuJoCo version, the hash of a fixed scene); elsewhere the rest is
compared and the test is skipped naming what was not.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import math
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco's renderer

import numpy as np  # noqa: E402
import pytest  # noqa: E402

HERE = Path(__file__).resolve().parent
RECORD_PY = HERE / "fixtures" / "record.py"
FIXTURE_DIR = HERE / "fixtures" / "trajectories"
RTOL_SAME_MACHINE = 1e-9
CROSS_MACHINE_MARGIN = 10.0
# Smallest tolerance on another machine: a fixture that did not move under the emulated kernels
# may still move under a real CPU's (libm, MuJoCo's own vector code); the planned flights moved
# by up to 4.6e-6 under them.
CROSS_MACHINE_FLOOR = 1e-6
# Variables that select other float kernels on the same CPU (docs/results/reproducibility.py).
KERNEL_VARIABLES = (
    "NPY_DISABLE_CPU_FEATURES",
    "OPENBLAS_CORETYPE",
    "MKL_CBWR",
    "ATEN_CPU_CAPABILITY",
)


def _load_record() -> Any:
    spec = importlib.util.spec_from_file_location("slungenv_fixture_record", RECORD_PY)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


record = _load_record()
MANIFEST = json.loads((FIXTURE_DIR / "manifest.json").read_text())
FIXTURES = MANIFEST["fixtures"]
SPREAD = json.loads((FIXTURE_DIR / "cpu_spread.json").read_text())


@functools.cache
def machine_difference() -> str | None:
    """None where the float kernels are the recording's (same CPU model and vector extensions,
    platform with its libm, python/numpy/scipy/mujoco/osqp/numba/llvmlite, no kernel-selecting
    variable set), else what differs."""
    from slungenv.provenance import provenance

    now, then = provenance(), MANIFEST["provenance"]
    diff = [
        f"{k}: {now[k]!r} (recorded {then.get(k)!r})"
        for k in ("cpu", "cpu_features", "platform")
        if now[k] != then.get(k)
    ]
    for k in ("python", "numpy", "scipy", "mujoco", "osqp", "numba", "llvmlite"):
        # numba/llvmlite were not recorded before they compiled anything (then: None).
        if then["versions"].get(k, now["versions"][k]) != now["versions"][k]:
            diff.append(f"{k} {now['versions'][k]} (recorded {then['versions'].get(k)})")
    diff += [f"{k}={os.environ[k]}" for k in KERNEL_VARIABLES if k in os.environ]
    return "; ".join(diff) or None


def rtol_for(name: str) -> float:
    """1e-9 on the recording machine; elsewhere CROSS_MACHINE_MARGIN x the measured spread."""
    if machine_difference() is None:
        return RTOL_SAME_MACHINE
    return max(CROSS_MACHINE_FLOOR, CROSS_MACHINE_MARGIN * SPREAD["max_r"][name])


# ---------------------------------------------------------------------------- comparison
def assert_close(
    new: np.ndarray, old: np.ndarray, name: str = "", rtol: float = RTOL_SAME_MACHINE
) -> None:
    """``new`` equals the recorded ``old``: same shape and dtype; floats to ``rtol`` and atol
    ``rtol`` times the largest finite |old| (1 if that is 0), NaN where old has NaN; anything
    else exactly. float32 arrays (the observations) get one float32 ulp on top: each is the
    rounding of a float64 value, so a float64 change far below 1e-9 can flip it by an ulp."""
    new, old = np.asarray(new), np.asarray(old)
    assert new.shape == old.shape, f"{name}: shape {new.shape} != recorded {old.shape}"
    assert new.dtype == old.dtype, f"{name}: dtype {new.dtype} != recorded {old.dtype}"
    if old.dtype.kind not in "fc":
        np.testing.assert_array_equal(new, old, err_msg=name)
        return
    finite = np.abs(old[np.isfinite(old)])
    scale = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    if old.dtype != np.float32:
        np.testing.assert_allclose(
            new, old, rtol=rtol, atol=rtol * scale, equal_nan=True, err_msg=name
        )
        return
    n64, o64 = new.astype(np.float64), old.astype(np.float64)
    tol = rtol * np.abs(o64) + rtol * scale + np.spacing(np.abs(old)).astype(np.float64)
    bad = ~((np.abs(n64 - o64) <= tol) | (np.isnan(n64) & np.isnan(o64)))
    if bad.any():
        i = np.unravel_index(int(np.argmax(np.where(bad, np.abs(n64 - o64), -1.0))), old.shape)
        raise AssertionError(
            f"{name}: {int(bad.sum())} of {bad.size} float32 entries differ beyond rtol {rtol:g} "
            f"+ 1 ulp; worst at {tuple(int(j) for j in i)}: {new[i]!r} vs recorded {old[i]!r}"
        )


def compare_json(new: Any, old: Any, path: str = "", rtol: float = RTOL_SAME_MACHINE) -> list[str]:
    """Differences between a re-run's JSON-able value and the recorded one (floats to the same
    tolerance as the arrays, with |old| as the scale; everything else exactly)."""
    if isinstance(old, dict):
        if not isinstance(new, dict):
            return [f"{path}: {type(new).__name__} != recorded dict"]
        out = []
        if set(new) != set(old):
            out.append(f"{path}: keys {sorted(set(new) ^ set(old))} differ")
        for k in sorted(set(new) & set(old)):
            out += compare_json(new[k], old[k], f"{path}.{k}", rtol)
        return out
    if isinstance(old, list):
        if not isinstance(new, list) or len(new) != len(old):
            return [f"{path}: {new!r} != recorded {old!r}"]
        return [
            d
            for i, (a, b) in enumerate(zip(new, old, strict=True))
            for d in compare_json(a, b, f"{path}[{i}]", rtol)
        ]
    if isinstance(old, float) and not isinstance(new, bool) and isinstance(new, (int, float)):
        if math.isnan(old) and math.isnan(new):
            return []
        tol = rtol * abs(old) + rtol * (abs(old) or 1.0)
        return [] if abs(new - old) <= tol else [f"{path}: {new!r} != recorded {old!r}"]
    if type(new) is not type(old) or new != old:
        return [f"{path}: {new!r} != recorded {old!r}"]
    return []


@functools.cache
def renderer_difference() -> str | None:
    """None where this machine renders as the recording's did, else what differs."""
    now = record.renderer_fingerprint()
    then = MANIFEST["renderer"]
    diff = [f"{k}: {now.get(k)!r} (recorded {then.get(k)!r})" for k in record.RENDERER_KEYS]
    diff = [d for d, k in zip(diff, record.RENDERER_KEYS, strict=True) if now.get(k) != then.get(k)]
    if now.get("canary_sha256") is None:
        diff.append(f"offscreen rendering failed here: {now.get('error')}")
    return "; ".join(diff) or None


# ---------------------------------------------------------------------------- tests
def test_manifest_covers_every_fixture() -> None:
    """The script's fixture list and the recorded files agree (none missing, none stale)."""
    specs = {s["name"]: s for s in record.fixture_specs()}
    assert set(specs) == set(FIXTURES)
    for name, entry in FIXTURES.items():
        assert entry["call"] == json.loads(json.dumps(specs[name])), name
        path = FIXTURE_DIR / entry["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == entry["sha256"], name
    assert MANIFEST["commit"] and len(MANIFEST["commit"]) == 40


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_fixture(name: str) -> None:
    entry = FIXTURES[name]
    spec = entry["call"]
    old, old_scalars = record.load_npz(FIXTURE_DIR / entry["file"])
    new, new_scalars = record.run_fixture(spec)
    why_not = renderer_difference() if spec["renders"] else None
    rtol = rtol_for(name)

    def compared(key: str) -> bool:
        return why_not is None or record.pixel_free(spec, key)

    problems: list[str] = []
    skipped: list[str] = []
    for key in ("length", "crash_reason", "task_seed", "metrics"):
        if key not in old_scalars:
            continue
        if not compared(key):
            skipped.append(key)
            continue
        problems += compare_json(record.to_json(new_scalars[key]), old_scalars[key], key, rtol)
    if set(new) != set(old):
        problems.append(f"arrays {sorted(set(new) ^ set(old))} added or missing")
    for key in sorted(set(new) & set(old)):
        if not compared(key):
            skipped.append(key)
            continue
        if why_not is not None and new[key].shape != old[key].shape:
            # a pixel-dependent crash could shorten the run; the prefix is still comparable
            n = min(len(new[key]), len(old[key]))
            a, b = new[key][:n], old[key][:n]
        else:
            a, b = new[key], old[key]
        try:
            assert_close(a, b, key, rtol)
        except AssertionError as exc:
            problems.append(" ".join(str(exc).split())[:400])
    where = machine_difference()
    assert not problems, (
        f"{name} differs from its fixture at rtol {rtol:g} "
        + (f"(another machine: {where})" if where else "(the recording machine)")
        + f" ({len(problems)}):\n"
        + "\n".join(problems)
    )
    if skipped:
        pytest.skip(
            f"{name}: the renderer differs from the recording's ({why_not}); compared the "
            f"pixel-independent parts, not {', '.join(sorted(skipped))}"
        )


def test_tolerance_is_not_vacuous() -> None:
    """A 1e-7 relative change of one recorded value is caught; the array itself, and a change
    far below the tolerance, pass."""
    old, _ = record.load_npz(FIXTURE_DIR / FIXTURES["fly_waypoints_ekf"]["file"])
    for key in ("x_L", "tension", "x_L_est"):
        x = old[key]
        assert_close(x.copy(), x, key)
        i = int(np.argmax(np.abs(x)))
        small = x.copy()
        small.flat[i] *= 1 + 1e-12
        assert_close(small, x, key)
        bumped = x.copy()
        bumped.flat[i] *= 1 + 1e-7
        with pytest.raises(AssertionError):
            assert_close(bumped, x, key)
        # a mid-sized entry too (the atol is 1e-9 of the largest, so 1e-7 of a value above 2 %
        # of the largest is caught)
        j = int(np.argmin(np.abs(np.abs(x) - 0.5 * np.abs(x).max())))
        bumped = x.copy()
        bumped.flat[j] *= 1 + 1e-7
        with pytest.raises(AssertionError):
            assert_close(bumped, x, key)
    obs, _ = record.load_npz(FIXTURE_DIR / FIXTURES["env_hover_ekf_motors"]["file"])
    x = obs["obs"]
    assert x.dtype == np.float32
    i = int(np.argmax(np.abs(x)))
    one_ulp, two_ulp = x.copy(), x.copy()
    one_ulp.flat[i] = np.nextafter(x.flat[i], np.float32(np.inf))
    two_ulp.flat[i] = np.nextafter(one_ulp.flat[i], np.float32(np.inf))
    assert_close(one_ulp, x, "obs")
    with pytest.raises(AssertionError):
        assert_close(two_ulp, x, "obs")
    with pytest.raises(AssertionError):
        assert_close(x.astype(np.float64), x, "obs")  # a dtype change is a difference
    assert compare_json(1.0 + 1e-7, 1.0) and not compare_json(1.0 + 1e-12, 1.0)
    assert compare_json(True, 1) and compare_json("a", "b") and not compare_json(None, None)


def test_cross_machine_tolerance_comes_from_the_measured_spread() -> None:
    """Every fixture has a measured spread, no discrete value changed under any emulated
    kernel setting, and the cross-machine tolerance stays a check (below 1e-2)."""
    assert set(SPREAD["max_r"]) == set(FIXTURES)
    assert len(SPREAD["settings"]) >= 4
    assert all(not c for c in SPREAD["changed"].values()), SPREAD["changed"]
    for name, r in SPREAD["max_r"].items():
        assert CROSS_MACHINE_MARGIN * r < 1e-2, (name, r)
