"""The observation kernel (:mod:`slungenv.envs.observation`) against the numpy builder it
replaced (kept here as the reference): bitwise float32 equality on random inputs, clipping and
non-finite values included; batch rows against single calls; each layout block against its input
by name; bad shapes named."""

from __future__ import annotations

import numpy as np
import pytest

from slungenv.envs.observation import (
    ObsLayout,
    build_observation,
    build_observation_batch,
    observation_row,
)

NAMES = (
    "x_L",
    "v_L",
    "v_Q",
    "R",
    "Omega",
    "p",
    "p_dot",
    "ref_x",
    "ref_v",
    "ref_a",
    "ahead",
    "prev",
)


def _numpy_build_observation(
    layout, x_L, v_L, v_Q, R, Omega, p, p_dot, ref_x, ref_v, ref_a, ref_ahead, prev_action
):
    """The numpy implementation the kernel replaced (verbatim), the independent reference."""
    with np.errstate(invalid="ignore"):  # inf - inf: NaN, as in the kernel
        return _numpy_obs(
            layout, x_L, v_L, v_Q, R, Omega, p, p_dot, ref_x, ref_v, ref_a, ref_ahead, prev_action
        )


def _numpy_obs(
    layout, x_L, v_L, v_Q, R, Omega, p, p_dot, ref_x, ref_v, ref_a, ref_ahead, prev_action
):
    bshape = np.shape(x_L)[:-1]
    rel_ahead = (ref_ahead - x_L[..., None, :]).reshape(bshape + (3 * layout.ref_samples,))
    obs = np.concatenate(
        [
            x_L - ref_x,
            v_L - ref_v,
            ref_a,
            v_Q,
            R[..., :, 0],
            R[..., :, 1],
            Omega,
            p,
            p_dot,
            rel_ahead,
            prev_action,
        ],
        axis=-1,
    ).astype(np.float32)
    np.minimum(obs, layout.high, out=obs)
    np.maximum(obs, layout.low, out=obs)
    return obs


def _inputs(rng: np.random.Generator, K: int, A: int, batch: tuple[int, ...] = ()) -> list:
    """Random inputs: mostly in range, some far beyond the bounds, some non-finite."""

    def draw(*shape: int) -> np.ndarray:
        x = rng.normal(size=batch + shape) * 10.0 ** rng.uniform(-4, 2.5, size=batch + shape)
        special = rng.uniform(size=x.shape)
        x[special < 0.02] = np.nan
        x[(special >= 0.02) & (special < 0.04)] = np.inf
        x[(special >= 0.04) & (special < 0.06)] = -np.inf
        return x

    return [
        draw(3),
        draw(3),
        draw(3),
        draw(3, 3),
        draw(3),
        draw(3),
        draw(3),
        draw(3),
        draw(3),
        draw(3),
        draw(K, 3),
        draw(A),
    ]


@pytest.mark.parametrize("K, A", [(1, 1), (3, 4), (5, 4), (8, 2)])
def test_kernel_equals_the_numpy_reference_bitwise(K: int, A: int) -> None:
    L = ObsLayout(K, A)
    rng = np.random.default_rng(K * 10 + A)
    for _ in range(200):
        args = _inputs(rng, K, A)
        got = build_observation(L, *args)
        want = _numpy_build_observation(L, *args)
        assert got.dtype == np.float32 and got.shape == (L.size,)
        # bit patterns: NaN where NaN, the same float32 everywhere else (signed zeros too)
        np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))


def test_kernel_equals_the_reference_on_env_like_values() -> None:
    """Finite values of the sizes an episode sees (few clipped): still bitwise."""
    L = ObsLayout(5, 4)
    rng = np.random.default_rng(0)
    for _ in range(300):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        args = [rng.normal(size=3) * s for s in (1.0, 2.0, 3.0)]
        args += [R] + [rng.normal(size=3) * s for s in (5.0, 1.0, 3.0, 1.0, 2.0, 10.0)]
        args += [rng.normal(size=(5, 3)), rng.uniform(-1, 1, 4)]
        got = build_observation(L, *args)
        np.testing.assert_array_equal(
            got.view(np.uint32), _numpy_build_observation(L, *args).view(np.uint32)
        )


def test_each_block_is_its_input_by_name() -> None:
    """Independent of the kernel's write order: every ObsLayout field holds its own input."""
    L = ObsLayout(3, 2)
    rng = np.random.default_rng(4)
    x_L, v_L, v_Q, W, p, pd, rx, rv, ra = (rng.uniform(-0.5, 0.5, 3) for _ in range(9))
    R = rng.uniform(-0.9, 0.9, (3, 3))
    ahead = x_L + rng.uniform(-0.5, 0.5, (3, 3))
    prev = rng.uniform(-1, 1, 2)
    obs = build_observation(L, x_L, v_L, v_Q, R, W, p, pd, rx, rv, ra, ahead, prev)
    expect = {
        "payload_pos_error": x_L - rx,
        "payload_vel_error": v_L - rv,
        "ref_acc": ra,
        "quad_vel": v_Q,
        "rot_col1": R[:, 0],
        "rot_col2": R[:, 1],
        "body_rate": W,
        "cable_dir": p,
        "cable_rate": pd,
        "ref_ahead": (ahead - x_L).reshape(-1),
        "prev_action": prev,
    }
    assert [f.name for f in L.fields] == list(expect)
    for name, v in expect.items():
        np.testing.assert_array_equal(obs[L[name].slice], v.astype(np.float32), err_msg=name)


def test_clipping_at_each_fields_bound() -> None:
    """Every block saturates at its own bound, with the sign of the unclipped value."""
    L = ObsLayout(2, 3)
    v = np.full(3, 1e9)
    obs = build_observation(
        L, v, v, v, np.full((3, 3), -1e9), v, v, v, -v, -v, v, np.zeros((2, 3)), -v
    )
    for f in L.fields:
        sign = -1.0 if f.name in ("rot_col1", "rot_col2", "ref_ahead", "prev_action") else 1.0
        np.testing.assert_array_equal(obs[f.slice], np.float32(sign * f.bound), err_msg=f.name)


def test_batch_rows_equal_the_single_calls_bitwise() -> None:
    L = ObsLayout(4, 3)
    rng = np.random.default_rng(9)
    n = 23
    rows = [_inputs(rng, 4, 3) for _ in range(n)]
    cols = [np.array([r[j] for r in rows]) for j in range(12)]
    out = build_observation_batch(L, *cols)
    assert out.shape == (n, L.size) and out.dtype == np.float32
    for i, r in enumerate(rows):
        np.testing.assert_array_equal(
            out[i].view(np.uint32), build_observation(L, *r).view(np.uint32)
        )
    buf = np.full((n, L.size), np.nan, np.float32)
    assert build_observation_batch(L, *cols, out=buf) is buf
    np.testing.assert_array_equal(buf.view(np.uint32), out.view(np.uint32))
    # the generic entry point with a batch axis is the same kernel
    np.testing.assert_array_equal(build_observation(L, *cols).view(np.uint32), out.view(np.uint32))


def test_leading_batch_shape() -> None:
    L = ObsLayout(2, 4)
    rng = np.random.default_rng(2)
    args = _inputs(rng, 2, 4, batch=(2, 3))
    got = build_observation(L, *args)
    assert got.shape == (2, 3, L.size)
    np.testing.assert_array_equal(
        got.view(np.uint32), _numpy_build_observation(L, *args).view(np.uint32)
    )


def test_other_dtypes_and_layouts_give_the_same_observation() -> None:
    L = ObsLayout(2, 4)
    args = _inputs(np.random.default_rng(6), 2, 4)
    want = build_observation(L, *args)
    strided = [np.repeat(a[..., None], 2, axis=-1)[..., 0] for a in args]
    strided[3] = np.asfortranarray(args[3])
    assert not strided[0].flags.c_contiguous
    np.testing.assert_array_equal(
        build_observation(L, *strided).view(np.uint32), want.view(np.uint32)
    )
    ints = [np.arange(3)] * 3 + [np.eye(3, dtype=int)] + [np.arange(3)] * 6
    ints += [np.ones((2, 3), int), np.ones(4, int)]
    np.testing.assert_array_equal(
        build_observation(L, *ints), build_observation(L, *[a.astype(float) for a in ints])
    )


@pytest.mark.parametrize(
    "idx, bad, match",
    [
        (0, np.zeros(4), "3 entries"),
        (6, np.zeros(2), "3 entries"),
        (3, np.zeros(3), "R"),
        (3, np.zeros((3, 2)), "R must have shape"),
        (10, np.zeros((3, 3)), "ref_ahead"),
        (10, np.zeros(6), "ref_ahead"),
        (11, np.zeros(5), "prev_action"),
    ],
)
def test_bad_shapes_raise_naming_the_input(idx: int, bad: np.ndarray, match: str) -> None:
    L = ObsLayout(2, 4)
    args = _inputs(np.random.default_rng(1), 2, 4)
    args[idx] = bad
    with pytest.raises(ValueError, match=match):
        build_observation(L, *args)


def test_batch_entry_point_checks_its_arguments() -> None:
    L = ObsLayout(2, 4)
    rng = np.random.default_rng(3)
    cols = [np.array([r[j] for r in (_inputs(rng, 2, 4), _inputs(rng, 2, 4))]) for j in range(12)]
    with pytest.raises(ValueError, match="out must be"):
        build_observation_batch(L, *cols, out=np.zeros((2, L.size)))
    with pytest.raises(ValueError, match="out must be"):
        build_observation_batch(L, *cols, out=np.zeros((3, L.size), np.float32))
    short = list(cols)
    short[5] = short[5][:1]
    with pytest.raises(ValueError, match="3 entries per world"):
        build_observation_batch(L, *short)
    flat = list(cols)
    flat[3] = flat[3][0]
    with pytest.raises(ValueError, match="R must have 3 dimensions"):
        build_observation_batch(L, *flat)
    # the kernel itself checks the buffer against the layout
    with pytest.raises(ValueError, match="action_dim"):
        observation_row(np.zeros(L.size + 1, np.float32), L.high, 2, *[c[0] for c in cols])


# ---------------------------------------------------------------------------- image
def test_image_observation_is_the_block_mean_of_the_centre_square() -> None:
    """Integer factor: the area average is the plain block mean (numpy), rounded half up;
    the crop is the centred square."""
    from slungenv.envs.observation import image_observation

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (128, 200, 3), dtype=np.uint8)
    out = image_observation(frame, 32)
    crop = frame[:, 36:164].astype(float)
    want = crop.reshape(32, 4, 32, 4, 3).mean(axis=(1, 3))
    assert out.dtype == np.uint8 and out.shape == (32, 32, 3)
    assert np.array_equal(out, np.floor(want + 0.5).astype(np.uint8))


def test_image_observation_fractional_factor_keeps_the_mean_and_constants() -> None:
    from slungenv.envs.observation import image_observation

    const = np.full((480, 752, 3), 173, np.uint8)
    assert np.all(image_observation(const, 64) == 173)
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (480, 752, 4), dtype=np.uint8)  # RGBA: alpha dropped
    out = image_observation(frame, 64)  # 7.5 source pixels per output pixel
    crop = frame[:, 136:616, :3].astype(float)
    # Area weights sum to one per output pixel, so the means agree to the rounding (<= 0.5).
    assert abs(out.astype(float).mean() - crop.mean()) < 0.5
    # A bright left half stays the left half (7.5-pixel output cells: cell 31 straddles).
    half = np.zeros((480, 752, 3), np.uint8)
    half[:, :376] = 255
    o = image_observation(half, 64)
    assert np.all(o[:, :32] == 255) and np.all(o[:, 33:] == 0)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((10, 10), np.uint8),
        np.zeros((10, 10, 3), np.float32),
        np.zeros((20, 10, 3), np.uint8),
    ],
)
def test_image_observation_rejects_bad_frames(bad) -> None:
    from slungenv.envs.observation import image_observation

    with pytest.raises(ValueError):
        image_observation(bad, 8)
    with pytest.raises(ValueError, match="size"):
        image_observation(np.zeros((10, 12, 3), np.uint8), 11)
