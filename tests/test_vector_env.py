"""Native vector env (slungenv.envs.vector) against the single env and Gymnasium's SyncVectorEnv.

References: the single env itself (same seeds and actions must give bitwise the same results),
Gymnasium's own ``SyncVectorEnv`` (its autoreset semantics are the specification), and the
spaces' ``contains``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from slungenv.envs import register_envs
from slungenv.envs.vector import SlungVectorEnv

register_envs()

ENV_ID = "slungenv/Hover-v0"
LIMIT = 80  # short episodes (0.8 s), so the runs cross several autoresets


def _actions(rng: np.random.Generator, n_steps: int, n_envs: int, action_mode: str) -> np.ndarray:
    """Near-hover actions; world 0 cuts the thrust, so it hits the floor (termination) early."""
    base = {"motors": 0.1, "wrench": 0.1, "ctbr": 0.1, "residual": 0.0}[action_mode]
    a = base + 0.1 * rng.standard_normal((n_steps, n_envs, 4))
    a[:, 0] = -1.0 + 0.05 * rng.uniform(0.0, 1.0, (n_steps, 4))
    return a.astype(np.float32)


def _make_vec(n: int, **kw: object) -> SlungVectorEnv:
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(venv, SlungVectorEnv)
    return venv


def _single_run(kw: dict, seed: int, acts: np.ndarray) -> list[tuple]:
    """One gym.make env driven by hand with next-step autoreset: (obs, r, term, trunc) per step."""
    env = gym.make(ENV_ID, max_episode_steps=LIMIT, **kw)
    obs, _ = env.reset(seed=seed)
    out = [(obs, 0.0, False, False)]
    pending = False
    for a in acts:
        if pending:
            obs, _ = env.reset()
            r, te, tr = 0.0, False, False
        else:
            obs, r, te, tr, _ = env.step(a)
        pending = te or tr
        out.append((obs, r, te, tr))
    env.close()
    return out


@pytest.mark.parametrize(
    ("obs_mode", "action_mode", "randomize", "extra"),
    [
        ("ekf", "motors", False, {}),
        ("state", "ctbr", False, {}),
        ("state", "ctbr", False, {"ctbr_max_rate": (25.0, 25.0, 5.0)}),
        ("ekf", "residual", False, {}),
        ("state", "wrench", True, {}),
        ("ekf", "motors", True, {}),
    ],
)
def test_matches_single_env_bitwise(
    obs_mode: str, action_mode: str, randomize: bool, extra: dict
) -> None:
    kw = dict(obs_mode=obs_mode, action_mode=action_mode, randomize=randomize, **extra)
    n, steps, seed = 3, 170, 11
    acts = _actions(np.random.default_rng(5), steps, n, action_mode)
    venv = _make_vec(n, max_episode_steps=LIMIT, **kw)
    obs, _ = venv.reset(seed=seed)
    got = [[(obs[i], 0.0, False, False)] for i in range(n)]
    for a in acts:
        obs, r, te, tr, _ = venv.step(a)
        for i in range(n):
            got[i].append((obs[i], r[i], te[i], tr[i]))
    venv.close()
    ended = 0
    for i in range(n):
        want = _single_run(kw, seed + i, acts[:, i])
        for k, (w, g) in enumerate(zip(want, got[i], strict=True)):
            assert np.array_equal(w[0], g[0]), f"world {i} step {k}: observation differs"
            assert w[0].dtype == g[0].dtype
            assert (w[1], w[2], w[3]) == (g[1], g[2], g[3]), f"world {i} step {k}"
        ended += sum(bool(w[2] or w[3]) for w in want)
        if i == 0 and action_mode != "residual":  # the expert holds on against -1 residuals
            assert any(w[2] for w in want), "world 0 should have crashed"
    assert ended >= 2 * n  # every world crossed autoresets


def test_matches_sync_vector_env() -> None:
    """Gymnasium's SyncVectorEnv over gym.make envs is the reference for the autoreset API."""
    kw = dict(obs_mode="ekf", action_mode="motors")
    n, steps = 4, 170
    acts = _actions(np.random.default_rng(2), steps, n, "motors")
    ref = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", max_episode_steps=LIMIT, **kw)
    venv = _make_vec(n, max_episode_steps=LIMIT, **kw)
    o1, i1 = ref.reset(seed=3)
    o2, i2 = venv.reset(seed=3)
    assert np.array_equal(o1, o2)
    assert np.array_equal(i1["task_seed"], i2["task_seed"])
    saw_term = saw_trunc = False
    for a in acts:
        o1, r1, te1, tr1, i1 = ref.step(a)
        o2, r2, te2, tr2, i2 = venv.step(a)
        assert np.array_equal(o1, o2)
        assert np.array_equal(r1, r2) and np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        for key in ("reward_tracking", "reward_crash", "t"):
            assert (key in i1) == (key in i2)  # absent when every world was resetting
            if key in i1:
                assert np.array_equal(i1[key], i2[key])
                assert np.array_equal(i1["_" + key], i2["_" + key])
        saw_term |= bool(te1.any())
        saw_trunc |= bool(tr1.any())
    assert saw_term and saw_trunc
    ref.close()
    venv.close()


def test_next_step_autoreset_ignores_the_action_and_resets() -> None:
    venv = _make_vec(2, obs_mode="state", max_episode_steps=5)
    single = gym.make(ENV_ID, obs_mode="state", max_episode_steps=5)
    venv.reset(seed=7)
    single.reset(seed=8)  # world 1
    a = np.full((2, 4), 0.1, dtype=np.float32)
    for _ in range(5):
        obs, r, te, tr, _ = venv.step(a)
        single.step(a[1])
    assert tr.all() and not te.any()
    first, _ = single.reset()  # what world 1's autoreset must give (generator continues)
    wild = np.array([[1.0, -1.0, 1.0, -1.0], [-1.0, 1.0, -1.0, 1.0]], dtype=np.float32)
    obs, r, te, tr, info = venv.step(wild)
    assert np.array_equal(obs[1], first)
    assert np.array_equal(r, [0.0, 0.0]) and not te.any() and not tr.any()
    assert np.array_equal(info["t"], [0.0, 0.0])
    obs2, *_ = venv.step(a)  # now the worlds step again, from their first observation
    assert np.array_equal(obs2[1], single.step(a[1])[0])


def test_same_step_autoreset_gives_final_obs_and_reset_obs() -> None:
    venv = _make_vec(
        2, obs_mode="state", max_episode_steps=4, autoreset_mode=AutoresetMode.SAME_STEP
    )
    single = gym.make(ENV_ID, obs_mode="state", max_episode_steps=4)
    venv.reset(seed=1)
    single.reset(seed=1)
    a = np.full((2, 4), 0.1, dtype=np.float32)
    for _ in range(3):
        venv.step(a)
        single.step(a[0])
    obs, r, te, tr, info = venv.step(a)
    last, r0, _, tr0, sinfo = single.step(a[0])
    assert tr.all() and tr0 and r[0] == r0
    assert np.array_equal(info["final_obs"][0], last) and info["_final_obs"].all()
    assert info["final_info"]["reward_tracking"][0] == sinfo["reward_tracking"]
    assert np.array_equal(obs[0], single.reset()[0])
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP


def test_disabled_autoreset_needs_reset_mask() -> None:
    venv = _make_vec(
        2, obs_mode="state", max_episode_steps=3, autoreset_mode=AutoresetMode.DISABLED
    )
    venv.reset(seed=0)
    a = np.zeros((2, 4), dtype=np.float32)
    for _ in range(3):
        _, _, _, tr, _ = venv.step(a)
    assert tr.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(a)
    obs, info = venv.reset(options={"reset_mask": np.array([True, True])})
    assert obs.shape == (2, venv.single_observation_space.shape[0])
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.array([False, False])})
    # only world 1 ended: the refusal comes before world 0 steps
    venv.step(a)
    venv.reset(options={"reset_mask": np.array([True, False])})
    venv.step(a)
    venv.step(a)
    assert venv._needs_reset.tolist() == [False, True]
    t0 = venv.envs[0].time
    with pytest.raises(RuntimeError, match="world 1"):
        venv.step(a)
    assert venv.envs[0].time == t0


def test_an_error_in_one_world_lets_the_others_finish_their_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A world whose step raises after its physics (here its observation): the other worlds
    of the batch finish and record their step, and the error reaches the caller."""
    venv = _make_vec(4, obs_mode="state", max_episode_steps=LIMIT)
    venv.reset(seed=0)
    a = np.zeros((4, 4), dtype=np.float32)
    venv.step(a)

    def broken() -> None:
        raise ArithmeticError("world 2's observation")

    monkeypatch.setattr(venv.envs[2], "_observe", broken)
    with pytest.raises(ArithmeticError, match="world 2"):
        venv.step(a)
    for i in (0, 1, 3):  # stepped twice, and the vector env counted both
        assert venv.envs[i].elapsed_steps == 2 and venv._steps[i] == 2
        assert venv.envs[i].time == pytest.approx(venv.envs[i].sim.time)
    assert venv._steps[2] == 1


@pytest.mark.parametrize("obs_mode", ["ekf", "image"])
def test_spaces_and_step_types(obs_mode: str) -> None:
    n = 3
    venv = _make_vec(n, obs_mode=obs_mode)
    assert venv.num_envs == n
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    single = gym.make(ENV_ID, obs_mode=obs_mode)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space == batch_space(single.observation_space, n)
    assert venv.action_space == batch_space(single.action_space, n)
    venv.action_space.seed(0)
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    for _ in range(3):
        obs, r, te, tr, info = venv.step(0.1 * venv.action_space.sample())
        assert venv.observation_space.contains(obs)
        assert r.shape == (n,) and r.dtype == np.float64
        assert te.shape == tr.shape == (n,) and te.dtype == tr.dtype == np.bool_
        assert info["reward_tracking"].shape == (n,) and info["_reward_tracking"].all()
    venv.close()
    single.close()


def test_full_info_mode_has_the_single_env_keys() -> None:
    venv = _make_vec(2, obs_mode="state", info_mode="full")
    single = gym.make(ENV_ID, obs_mode="state")
    _, info = venv.reset(seed=4)
    _, sinfo = single.reset(seed=4)
    assert set(sinfo) <= set(info)
    assert np.array_equal(info["truth"]["x_L"][0], sinfo["truth"]["x_L"])


def test_worker_processes_give_the_same_results() -> None:
    """workers=2 splits the worlds over two processes: same results as one process, bitwise."""
    kw = dict(obs_mode="ekf", action_mode="motors", max_episode_steps=LIMIT)
    n, steps = 3, 100
    acts = _actions(np.random.default_rng(8), steps, n, "motors")
    one, two = _make_vec(n, **kw), _make_vec(n, workers=2, **kw)
    o1, i1 = one.reset(seed=21)
    o2, i2 = two.reset(seed=21)
    assert np.array_equal(o1, o2) and np.array_equal(i1["task_seed"], i2["task_seed"])
    for a in acts:
        r1, r2 = one.step(a), two.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y)
        assert set(r1[4]) == set(r2[4])
        for key in ("reward_tracking", "_reward_tracking", "t", "_t", "_metrics"):
            if key in r1[4]:
                assert np.array_equal(r1[4][key], r2[4][key]), key
    assert two.get_attr("task_seed") == one.get_attr("task_seed")
    assert two.call_worlds([2, 0], "reference_point", 0)[0].t == 0.0
    two.set_attr("ref_spacing", [0.1, 0.2, 0.3])
    assert two.get_attr("ref_spacing") == (0.1, 0.2, 0.3)
    with pytest.raises(ValueError, match="finite"):  # an error in a worker reaches the caller
        two.step(np.full((n, 4), np.nan))
    with pytest.raises(ValueError, match="workers"):
        SlungVectorEnv(2, env_id=ENV_ID, workers=3)
    one.close()
    two.close()
    assert not any(s.proc.is_alive() for s in two._shards)


def test_physics_threads_give_the_same_results() -> None:
    """The batched physics over 1 or 2 threads, and by blocks of worlds (more worlds than one
    block): the same results bitwise; a bad thread count is refused."""
    from slungenv.envs.vector import PHYSICS_BLOCK

    kw = dict(obs_mode="state", action_mode="ctbr", max_episode_steps=LIMIT)
    n, steps = PHYSICS_BLOCK + 3, 90
    acts = _actions(np.random.default_rng(9), steps, n, "ctbr")
    one, two = _make_vec(n, threads=1, **kw), _make_vec(n, threads=2, **kw)
    assert (one.threads, two.threads) == (1, 2)
    o1, _ = one.reset(seed=4)
    o2, _ = two.reset(seed=4)
    assert np.array_equal(o1, o2)
    ended = 0
    for a in acts:
        r1, r2 = one.step(a), two.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y)
        ended += int(r1[2].sum())
    assert ended >= 1  # world 0 cut its thrust: a crash, then the next-step reset
    one.close()
    two.close()
    for bad in (0, True, 2.0, 10_000):
        with pytest.raises(ValueError, match="threads"):
            SlungVectorEnv(1, env_id=ENV_ID, threads=bad)


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        SlungVectorEnv(0, env_id=ENV_ID)
    with pytest.raises(ValueError, match="autoreset_mode"):
        SlungVectorEnv(1, env_id=ENV_ID, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="info_mode"):
        SlungVectorEnv(1, env_id=ENV_ID, info_mode="everything")
    with pytest.raises(ValueError, match="unknown slungenv id"):
        SlungVectorEnv(1, env_id="slungenv/Nope-v0")
    with pytest.raises(ValueError, match="obs_mode"):
        SlungVectorEnv(1, env_id=ENV_ID, obs_mode="telepathy")
    venv = SlungVectorEnv(2, env_id=ENV_ID, obs_mode="state")
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 4)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((2, 4), np.nan))
    t0 = venv.envs[0].time
    with pytest.raises(ValueError, match="world 1"):  # found before any world steps
        venv.step(np.array([[0.1] * 4, [0.1, np.inf, 0.1, 0.1]]))
    assert venv.envs[0].time == t0
    with pytest.raises(ValueError, match="seed list"):
        venv.reset(seed=[1, 2, 3])


def test_sb3_adapter() -> None:
    pytest.importorskip("stable_baselines3")
    from slungenv.envs.vector import SB3VecEnv

    with pytest.raises(ValueError, match="same-step"):
        SB3VecEnv(_make_vec(2, obs_mode="state"))
    venv = SB3VecEnv.make(ENV_ID, 2, obs_mode="state", max_episode_steps=4)
    ref = _make_vec(
        2, obs_mode="state", max_episode_steps=4, autoreset_mode=AutoresetMode.SAME_STEP
    )
    venv.seed(9)
    obs = venv.reset()
    robs, _ = ref.reset(seed=9)
    assert np.array_equal(obs, robs)
    a = np.full((2, 4), 0.1, dtype=np.float32)
    for _ in range(4):
        obs, rew, dones, infos = venv.step(a)
        robs, rr, rte, rtr, rinfo = ref.step(a)
        assert np.array_equal(obs, robs) and np.allclose(rew, rr)
        assert rew.dtype == np.float32 and dones.dtype == np.bool_
    assert dones.all()
    for i, info in enumerate(infos):
        assert np.array_equal(info["terminal_observation"], rinfo["final_obs"][i])
        assert info["TimeLimit.truncated"] is True
        assert info["t"] == rinfo["final_info"]["t"][i] == 0.04  # the last step's info
        assert venv.reset_infos[i]["t"] == 0.0
    assert venv.get_attr("control_dt") == [0.01, 0.01]
    assert venv.env_method("reference_point", 0, indices=[1])[0].t == 0.0


def test_info_merge_equals_gymnasiums_add_info() -> None:
    """SlungVectorEnv._add (its per-world info merge) against Gymnasium's VectorEnv._add_info,
    the reference: the same keys in the same order, dtypes, values and masks, on random
    sequences of infos with floats, ints, numpy scalars, None and strings, arrays, nested
    dicts, missing keys and final_obs."""
    from gymnasium.vector import VectorEnv

    venv = _make_vec(5, info_mode="full")  # full: _select passes every key through
    rng = np.random.default_rng(4)

    def one_info() -> dict:
        info: dict = {}
        for key in ("t", "task_seed", "crash_reason", "reward_x", "arr", "nested", "np_f"):
            if rng.random() < 0.3:
                continue
            if key == "t":
                info[key] = float(rng.normal())
            elif key == "task_seed":
                info[key] = int(rng.integers(100))
            elif key == "crash_reason":
                info[key] = None if rng.random() < 0.5 else "floor"
            elif key == "reward_x":
                info[key] = float(rng.normal())
            elif key == "arr":
                info[key] = rng.normal(size=3)
            elif key == "nested":
                info[key] = {"a": float(rng.normal()), "b": {"c": int(rng.integers(9))}}
            else:
                info[key] = np.float32(rng.normal())
        if rng.random() < 0.2:
            info["final_obs"] = rng.normal(size=2)
        return info

    for _ in range(200):
        ours: dict = {}
        ref: dict = {}
        for i in rng.permutation(5)[: rng.integers(1, 6)]:
            info = one_info()
            ours = venv._add(ours, info, int(i))
            ref = VectorEnv._add_info(venv, ref, info, int(i))

        def same(a: dict, b: dict) -> None:
            assert list(a) == list(b)
            for k in a:
                if isinstance(a[k], dict):
                    same(a[k], b[k])
                else:
                    assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
                    if a[k].dtype == object:
                        assert all(
                            (x is None and y is None) or np.array_equal(x, y)
                            for x, y in zip(a[k], b[k], strict=True)
                        ), k
                    else:
                        assert a[k].tobytes() == b[k].tobytes(), k

        same(ours, ref)
    venv.close()
