"""Training CLI: configuration, smoke runs per algorithm and action mode, save/load, resume.

The runs are a few hundred steps on ``slungenv/Hover-v0`` (ground-truth observations, short
episodes through ``max_episode_steps``), one torch thread, DummyVecEnv except where the
SubprocVecEnv path itself is tested.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from baselines.sb3 import SB3Policy, init_residual_policy, vecnormalize_path  # noqa: E402
from train.__main__ import main as train_main  # noqa: E402
from train.config import (  # noqa: E402
    TrainConfig,
    build_config,
    load_hyperparams,
    parse_overrides,
    parse_value,
)
from train.trainer import build_vec_env, make_env, read_config, train  # noqa: E402

HOVER = "slungenv/Hover-v0"
SHORT = {"obs_mode": "state", "max_episode_steps": 100}

# Tiny, fast settings per algorithm (the YAML defaults are for real runs).
SMOKE = {
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}},
    "sac": {
        "learning_starts": 100,
        "batch_size": 32,
        "buffer_size": 2000,
        "policy_kwargs": {"net_arch": [16]},
    },
    "td3": {
        "learning_starts": 100,
        "batch_size": 32,
        "buffer_size": 2000,
        "policy_kwargs": {"net_arch": [16]},
    },
}


def smoke_config(
    tmp_path: Path, algo: str, mode: str = "motors", timesteps: int = 300, **kw
) -> TrainConfig:
    residual = mode == "residual"
    env_kw = dict(SHORT)
    if not residual:
        env_kw["action_mode"] = mode
    trainer = {
        "n_envs": 1,
        "vec_env": "dummy",
        "eval_freq": 0,
        "progress_bar": False,
        "threads": 1,
        **kw,
    }
    return build_config(
        algo,
        HOVER,
        str(tmp_path / f"{algo}_{mode}"),
        timesteps=timesteps,
        seed=3,
        residual=residual,
        env_kwargs=env_kw,
        hyperparams=SMOKE[algo],
        **trainer,
    )


# ---------------------------------------------------------------------------- config
def test_parse_overrides_nests_dotted_keys_and_reads_yaml_values():
    got = parse_overrides(
        ["a=3", "b.c=1e-3", "b.d=[64, 64]", "e=true", "f=state", "g={x: 1}", "h=lin_3e-4"]
    )
    assert got == {
        "a": 3,
        "b": {"c": 1e-3, "d": [64, 64]},
        "e": True,
        "f": "state",
        "g": {"x": 1},
        "h": "lin_3e-4",
    }
    assert isinstance(parse_value("1e-3"), float) and parse_value("7") == 7
    for bad in (["novalue"], ["=3"], ["a..b=1"]):
        with pytest.raises(ValueError):
            parse_overrides(bad)
    with pytest.raises(ValueError, match="already a value"):
        parse_overrides(["a=1", "a.b=2"])


def test_hyperparams_entry_by_env_id_residual_block_and_default(tmp_path):
    f = tmp_path / "sac.yml"
    f.write_text(
        yaml.safe_dump(
            {
                "default": {"learning_rate": 1.0e-3},
                "my/Env-v0": {
                    "learning_rate": 3.0e-4,
                    "batch_size": 64,
                    "residual": {"learning_rate": 1.0e-4, "residual_log_std": -4.0},
                },
            }
        )
    )
    assert load_hyperparams("sac", "my/Env-v0", path=f) == {"learning_rate": 3e-4, "batch_size": 64}
    assert load_hyperparams("sac", "my/Env-v0", residual=True, path=f) == {
        "learning_rate": 1e-4,
        "batch_size": 64,
        "residual_log_std": -4.0,
    }
    assert load_hyperparams("sac", "other/Env-v0", path=f) == {"learning_rate": 1e-3}
    f.write_text(yaml.safe_dump({"my/Env-v0": {}}))
    with pytest.raises(ValueError, match="no entry for 'other/Env-v0'"):
        load_hyperparams("sac", "other/Env-v0", path=f)
    with pytest.raises(ValueError, match="algo must be one of"):
        load_hyperparams("a2c", "my/Env-v0", path=f)


def test_packaged_yaml_has_every_published_entry():
    for algo, env in (
        ("ppo", HOVER),
        ("sac", HOVER),
        ("ppo", "slungenv/Waypoints-v0"),
        ("sac", "slungenv/Waypoints-v0"),
    ):
        cfg = build_config(algo, env, "unused")
        assert cfg.timesteps >= 1000 and cfg.env_kwargs.get("obs_mode") in ("state", "ekf")
    res = build_config("sac", "slungenv/Waypoints-v0", "unused", residual=True)
    assert res.env_kwargs["action_mode"] == "residual"


def test_config_validation_names_the_bad_value():
    with pytest.raises(ValueError, match="timesteps"):
        TrainConfig(algo="sac", env_id=HOVER, out="x", timesteps=0)
    with pytest.raises(ValueError, match="action_mode='motors'"):
        TrainConfig(
            algo="sac",
            env_id=HOVER,
            out="x",
            timesteps=10,
            residual=True,
            env_kwargs={"action_mode": "motors"},
        )
    with pytest.raises(ValueError, match="vec_env"):
        TrainConfig(algo="sac", env_id=HOVER, out="x", timesteps=10, vec_env="ray")
    with pytest.raises(ValueError, match="unknown config keys"):
        TrainConfig.from_dict(
            {"algo": "sac", "env_id": HOVER, "out": "x", "timesteps": 1, "bogus": 1}
        )


def test_cli_rejects_unknown_hyperparameter_before_writing(tmp_path, capsys):
    out = tmp_path / "run"
    rc = train_main(
        [
            "--algo",
            "ppo",
            "--env",
            HOVER,
            "--timesteps",
            "10",
            "--out",
            str(out),
            "--hyperparams",
            "bogus=1",
            "--no-progress",
        ]
    )
    assert rc == 2 and "bogus" in capsys.readouterr().err
    assert not out.exists()


# ---------------------------------------------------------------------------- smoke runs
@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
@pytest.mark.parametrize("mode", ["motors", "ctbr", "wrench", "residual"])
def test_smoke_run_per_algorithm_and_action_mode(tmp_path, algo, mode):
    cfg = smoke_config(tmp_path, algo, mode, timesteps=200)
    summary = train(cfg)
    out = Path(cfg.out)
    assert summary["timesteps"] >= 200 and not summary["interrupted"]
    assert summary["time_split"]["eval_s"] == 0.0  # no evaluations in a smoke run
    for name in (
        "model.zip",
        "config.yml",
        "summary.json",
        "checkpoints/last.zip",
        "monitor/0.monitor.csv",
        "logs/progress.csv",
    ):
        assert (out / name).is_file(), name
    assert read_config(out) == cfg  # the saved config is the whole configuration
    pol = SB3Policy.load(out)
    assert pol.env_kwargs["action_mode"] == mode
    obs = np.zeros(pol.observation_space.shape, np.float32)
    a, _ = pol.predict(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)


def test_subproc_vec_env_with_normalization_and_periodic_evaluation(tmp_path):
    cfg = build_config(
        "ppo",
        HOVER,
        str(tmp_path / "ppo"),
        timesteps=256,
        seed=1,
        env_kwargs={**SHORT, "action_mode": "ctbr"},
        hyperparams={**SMOKE["ppo"], "normalize": True},
        n_envs=2,
        vec_env="subproc",
        eval_freq=128,
        eval_episodes=1,
        checkpoint_freq=128,
        progress_bar=False,
    )
    train(cfg)
    out = Path(cfg.out)
    with np.load(out / "eval" / "evaluations.npz") as d:
        assert list(d["timesteps"]) == [0, 128, 256]  # a first evaluation before training
        assert d["results"].shape == (3, 1)
    for name in (
        "best_model.zip",
        "best_model_vecnormalize.pkl",
        "model_vecnormalize.pkl",
        "monitor/1.monitor.csv",
        "checkpoints/last_vecnormalize.pkl",
        "checkpoints/model_128_steps.zip",
    ):
        assert (out / name).is_file(), name
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "logs").iterdir())


def test_evaluation_env_takes_eval_env_kwargs_over_the_training_ones(tmp_path):
    """A curriculum trains on a range of release angles; the periodic evaluation (which picks
    best_model) flies the task's own angle: the envs' tasks show which."""
    cfg = build_config(
        "sac",
        HOVER,
        str(tmp_path / "sac"),
        timesteps=120,
        seed=3,
        env_kwargs={**SHORT, "action_mode": "ctbr", "release_angle_deg": [0.0, 10.0]},
        hyperparams={**SMOKE["sac"], "eval_env_kwargs": {"release_angle_deg": 60.0}},
        n_envs=1,
        vec_env="dummy",
        eval_freq=100,
        eval_episodes=1,
        progress_bar=False,
    )
    train_env = build_vec_env(cfg, 1, 0, None, normalize_training=True, subproc=False)
    eval_env = build_vec_env(
        cfg,
        1,
        0,
        None,
        normalize_training=False,
        subproc=False,
        env_kwargs={**cfg.env_kwargs, **cfg.eval_env_kwargs},
    )
    for venv, lo, hi in ((train_env, 0.0, 10.0), (eval_env, 60.0, 60.0)):
        venv.reset()
        angle = venv.get_attr("task")[0].info["cable_angle_deg"]
        assert lo <= angle <= hi
    train(cfg)
    assert read_config(cfg.out).eval_env_kwargs == {"release_angle_deg": 60.0}
    with pytest.raises(TypeError, match="eval_env_kwargs"):
        TrainConfig(algo="sac", env_id=HOVER, out="x", timesteps=1, eval_env_kwargs=[1])


def test_init_from_starts_from_the_models_weights_and_observation_statistics(tmp_path):
    """Fine-tuning: a run with init_from has the source's policy parameters and observation
    normalisation before its first update, and refuses a model of other spaces."""
    from baselines.sb3 import algo_class
    from train.trainer import _init_from, sb3_kwargs

    src_cfg = smoke_config(tmp_path, "ppo", "ctbr", timesteps=128, normalize={"norm_obs": True})
    train(src_cfg)
    src_zip = str(Path(src_cfg.out) / "model.zip")
    cfg = smoke_config(
        tmp_path / "ft",
        "ppo",
        "ctbr",
        timesteps=128,
        normalize={"norm_obs": True},
        init_from=src_zip,
    )
    cfg.env_kwargs["reward_weights"] = {"tracking_scale": 0.1}  # e.g. a sharper reward
    cfg.seed = 5
    venv = build_vec_env(cfg, 1, 0, None, normalize_training=True, subproc=False)
    model = algo_class("ppo")(cfg.policy, venv, seed=0, **sb3_kwargs(cfg, 4))
    _init_from(model, cfg)
    src = algo_class("ppo").load(src_zip)
    for k, v in src.policy.state_dict().items():
        assert torch.equal(model.policy.state_dict()[k], v), k
    saved = VecNormalize.load(str(Path(src_cfg.out) / "model_vecnormalize.pkl"), venv.venv)
    np.testing.assert_array_equal(venv.obs_rms.mean, saved.obs_rms.mean)
    np.testing.assert_array_equal(venv.obs_rms.var, saved.obs_rms.var)
    summary = train(cfg)  # and the whole run goes through
    assert summary["timesteps"] >= 128
    assert read_config(cfg.out).init_from == src_zip
    # the source's training seeds are this model's too (slungenv.protocol)
    doc = yaml.safe_load((Path(cfg.out) / "config.yml").read_text())
    assert doc["meta"]["seeds"] == {"train": [[3, 4], [5, 6]], "selection": []}
    with pytest.raises(FileNotFoundError, match="init_from"):
        train(smoke_config(tmp_path / "none", "ppo", init_from=str(tmp_path / "no.zip")))
    with pytest.raises(ValueError, match="init_from"):
        TrainConfig(algo="ppo", env_id=HOVER, out="x", timesteps=1, init_from="model.pkl")
    other = smoke_config(tmp_path / "other", "ppo", "ctbr", init_from=src_zip)
    other.env_kwargs["ref_samples"] = 2  # another observation size
    with pytest.raises(ValueError, match="observation_space"):
        train(other)


# ---------------------------------------------------------------------------- save / load
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_save_load_round_trip_gives_identical_deterministic_actions(tmp_path, algo):
    """SB3Policy.load(dir).predict(raw obs) == the in-memory model on VecNormalize'd obs."""
    from baselines.sb3 import algo_class
    from train.trainer import sb3_kwargs

    cfg = smoke_config(tmp_path, algo, "ctbr", timesteps=300, normalize={})
    venv = build_vec_env(cfg, 1, cfg.seed, None, normalize_training=True, subproc=False)
    model = algo_class(algo)(cfg.policy, venv, seed=cfg.seed, **sb3_kwargs(cfg, 4))
    model.learn(300)
    out = Path(cfg.out)
    out.mkdir(parents=True)
    model.save(out / "model.zip")
    venv.save(str(vecnormalize_path(out / "model.zip")))
    (out / "config.yml").write_text(yaml.safe_dump(cfg.to_dict()))
    assert isinstance(venv, VecNormalize) and venv.obs_rms.count > 300  # statistics moved
    rng = np.random.default_rng(0)
    raw = rng.uniform(-1, 1, size=(20,) + venv.observation_space.shape).astype(np.float32)
    want, _ = model.predict(venv.normalize_obs(raw), deterministic=True)
    loaded = SB3Policy.load(out)
    got, _ = loaded.predict(raw, deterministic=True)
    np.testing.assert_array_equal(got, want)
    # One observation (not a batch) against the model on that one (BLAS sums a batch of 1
    # in another order than a batch of 20, so compare like with like).
    one, _ = loaded.predict(raw[3])
    want1, _ = model.predict(venv.normalize_obs(raw[3]), deterministic=True)
    assert one.shape == (4,)
    np.testing.assert_array_equal(one, want1)
    with pytest.raises(ValueError, match="shape"):
        loaded.predict(raw[:, :5])


def test_frame_stacked_policy_sees_what_vecframestack_built_in_training(tmp_path):
    """A run with frame_stack=3: SB3Policy on raw env observations (with episode_start) gives
    the actions of the model on the training wrappers' stacked, normalised observations,
    across an episode boundary."""
    cfg = smoke_config(tmp_path, "sac", "residual", timesteps=200, normalize={}, frame_stack=3)
    train(cfg)
    out = Path(cfg.out)
    pol = SB3Policy.load(out)
    assert pol.frame_stack == 3
    assert pol.model.observation_space.shape[0] == 3 * pol.observation_space.shape[0]
    venv = build_vec_env(cfg, 1, 11, None, normalize_training=False, subproc=False)
    venv.obs_rms = pol.obs_rms  # the wrapper order: VecNormalize(VecFrameStack(env))
    stacked = venv.reset()
    raw = venv.get_original_obs()[:, -pol.observation_space.shape[0] :]  # the newest frame
    start, resets = True, 0
    for step in range(130):  # episodes of 100 steps (smoke config): one reset on the way
        want, _ = pol.model.predict(stacked, deterministic=True)
        got, _ = pol.predict(raw[0], episode_start=np.array([start]), deterministic=True)
        np.testing.assert_array_equal(got, want[0], err_msg=f"step {step}")
        stacked, _, done, _ = venv.step(want)
        raw = venv.get_original_obs()[:, -pol.observation_space.shape[0] :]
        start = bool(done[0])
        resets += start
    assert resets == 1


def test_seeded_runs_reproduce_bit_for_bit(tmp_path):
    a = train(smoke_config(tmp_path / "a", "sac", "wrench", timesteps=250))
    b = train(smoke_config(tmp_path / "b", "sac", "wrench", timesteps=250))
    assert a["timesteps"] == b["timesteps"]
    pa = SB3Policy.load(tmp_path / "a" / "sac_wrench").model.policy.state_dict()
    pb = SB3Policy.load(tmp_path / "b" / "sac_wrench").model.policy.state_dict()
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k


# ---------------------------------------------------------------------------- residual
@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_residual_policy_starts_as_the_expert(tmp_path, algo):
    """Zero mean action (the expert unchanged) and exploration std exp(log_std)."""
    from baselines.sb3 import algo_class
    from train.trainer import sb3_kwargs

    cfg = smoke_config(tmp_path, algo, "residual")
    venv = build_vec_env(cfg, 1, 0, None, normalize_training=True, subproc=False)
    model = algo_class(algo)(cfg.policy, venv, seed=0, **sb3_kwargs(cfg, 4))
    init_residual_policy(model, log_std=-3.0)
    obs = np.random.default_rng(1).uniform(-1, 1, (64,) + venv.observation_space.shape)
    a, _ = model.predict(obs.astype(np.float32), deterministic=True)
    np.testing.assert_array_equal(a, np.zeros_like(a))
    if algo != "td3":  # TD3 explores with external noise, not a policy std
        samples = np.stack(
            [model.predict(obs[:1].astype(np.float32), deterministic=False)[0] for _ in range(400)]
        )
        # SAC squashes with tanh, which at std 0.05 changes the spread by < 0.3 %.
        np.testing.assert_allclose(samples.std(axis=0).ravel(), np.exp(-3.0), rtol=0.15)
        np.testing.assert_allclose(samples.mean(axis=0).ravel(), 0.0, atol=0.015)


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
@pytest.mark.parametrize("mode", ["motors", "ctbr"])
def test_hover_init_starts_every_observation_at_the_hover_command(tmp_path, algo, mode):
    from baselines.sb3 import algo_class, init_policy_mean
    from train.trainer import hover_command, sb3_kwargs

    cfg = smoke_config(tmp_path, algo, mode)
    a_hover = hover_command(cfg)
    env = make_env(cfg.env_id, **cfg.env_kwargs).unwrapped
    sc, P = env.action_scaling, env.nominal_params
    if mode == "motors":  # hover thrust on every rotor, from the documented affine map
        np.testing.assert_allclose(sc.thrusts(a_hover), P.hover_thrust / 4, rtol=1e-6)  # float32
    else:
        f, rates = sc.rates(a_hover)
        assert f == pytest.approx(P.hover_thrust, rel=1e-6) and not np.any(rates)
    venv = build_vec_env(cfg, 1, 0, None, normalize_training=True, subproc=False)
    model = algo_class(algo)(cfg.policy, venv, seed=0, **sb3_kwargs(cfg, 4))
    init_policy_mean(model, a_hover)
    obs = np.random.default_rng(1).uniform(-3, 3, (32,) + venv.observation_space.shape)
    a, _ = model.predict(obs.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(a, np.tile(a_hover, (32, 1)), atol=1e-6)  # float32 policy
    with pytest.raises(ValueError, match="mean"):
        init_policy_mean(model, np.zeros(3))


def test_hover_init_is_refused_for_a_residual():
    with pytest.raises(ValueError, match="hover_init"):
        TrainConfig(
            algo="sac",
            env_id="slungenv/Hover-v0",
            out="x",
            timesteps=10,
            residual=True,
            hover_init=True,
        )


def test_residual_training_env_at_zero_action_flies_exactly_like_the_expert():
    """What a freshly initialised residual policy sends (zeros) reproduces the flight loop
    ``fly(task, "payload")``, an independent implementation of the expert's closed loop."""
    from slungenv.evaluate import make_env
    from slungenv.flight import fly

    env = make_env(HOVER, obs_mode="state", action_mode="residual")
    _, info = env.reset(seed=5)
    xs = [info["truth"]["x_L"]]
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4))
        xs.append(info["truth"]["x_L"])
        if term or trunc:
            break
    ref = fly(env.unwrapped.task, "payload", seed=5, progress=False)
    n = len(ref.log["x_L"])
    assert len(xs) == n + 1  # plus the state after the last step
    np.testing.assert_array_equal(np.asarray(xs[:n]), ref.log["x_L"])
    assert info["metrics"]["payload_rmse_m"] == ref.metrics["payload_rmse_m"]


# ---------------------------------------------------------------------------- resume
def test_resume_continues_steps_evaluations_and_replay_buffer(tmp_path):
    cfg = smoke_config(
        tmp_path, "sac", "ctbr", timesteps=300, eval_freq=150, eval_episodes=1, checkpoint_freq=150
    )
    train(cfg)
    out = Path(cfg.out)
    assert train_main(["--resume", "--out", str(out), "--timesteps", "450", "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["timesteps"] == 450
    assert [(g["from_step"], g["to_step"]) for g in s["segments"]] == [(0, 300), (300, 450)]
    # Each segment's wall time by phase: every phase took time, the evaluations (4, the one
    # before training included) are taken out of the rollouts, and the phases fit in the wall
    # time; the run's split is their sum.
    for g in s["segments"]:
        t = g["time_split"]
        assert t["rollout_s"] > 0 and t["update_s"] > 0 and t["eval_s"] > 0, t
        assert t["rollout_s"] + t["update_s"] + t["eval_s"] <= g["wall_s"] + 0.03, (t, g)
    assert s["time_split"]["wall_s"] == pytest.approx(sum(g["wall_s"] for g in s["segments"]))
    for k in ("rollout_s", "update_s", "eval_s"):
        assert s["time_split"][k] == pytest.approx(sum(g["time_split"][k] for g in s["segments"]))
    with np.load(out / "eval" / "evaluations.npz") as d:
        assert list(d["timesteps"]) == [0, 150, 300, 450]
    from stable_baselines3 import SAC

    m = SAC.load(out / "checkpoints" / "last.zip")
    m.load_replay_buffer(out / "checkpoints" / "last_replay_buffer.pkl")
    assert m.replay_buffer.size() == 450  # the first segment's transitions were kept
    with pytest.raises(ValueError, match="already holds a run"):
        train(cfg)
    # Both starts' training env seeds are recorded (the resumed one from seed + 300), and the
    # evaluation env's (slungenv.protocol).
    seeds = yaml.safe_load((out / "config.yml").read_text())["meta"]["seeds"]
    assert seeds == {"train": [[3, 4], [303, 304]], "selection": [[100003, 100004]]}


def test_a_copied_run_folder_resumes_where_it_is(tmp_path):
    # The config records the folder the run was started in; a copy resumes in the copy and
    # leaves the original as it was.
    cfg = smoke_config(tmp_path, "ppo", "ctbr", timesteps=128)
    train(cfg)
    orig = Path(cfg.out)
    copy = tmp_path / "copy"
    shutil.copytree(orig, copy)
    before = (orig / "summary.json").read_bytes()
    assert train_main(["--resume", "--out", str(copy), "--timesteps", "256", "--no-progress"]) == 0
    assert json.loads((copy / "summary.json").read_text())["timesteps"] >= 256
    assert (orig / "summary.json").read_bytes() == before
    assert yaml.safe_load((copy / "config.yml").read_text())["out"] == str(copy)


def test_publish_keeps_the_policy_and_drops_optimizer_state(tmp_path):
    """The published copy acts exactly like the run's best model and is smaller."""
    from stable_baselines3 import SAC

    from train.publish import publish

    cfg = smoke_config(
        tmp_path, "sac", "ctbr", timesteps=300, eval_freq=150, eval_episodes=1, normalize={}
    )
    train(cfg)
    run = Path(cfg.out)
    # The final model (the best one may be the untrained step-0 policy, with no optimiser
    # state to drop).
    info = publish(run, tmp_path / "pub", which="final")
    assert info["model"] == "model.zip"
    best = SAC.load(run / "model.zip")
    with open(run / "model_vecnormalize.pkl", "rb") as fh:
        import pickle

        vn = pickle.load(fh)
    raw = np.random.default_rng(2).uniform(-1, 1, (16,) + best.observation_space.shape)
    raw = raw.astype(np.float32)
    want, _ = best.predict(vn.normalize_obs(raw), deterministic=True)
    got, _ = SB3Policy.load(tmp_path / "pub").predict(raw)
    np.testing.assert_array_equal(got, want)
    assert (tmp_path / "pub" / "model.zip").stat().st_size < 0.8 * (
        run / "model.zip"
    ).stat().st_size
    pub_cfg = yaml.safe_load((tmp_path / "pub" / "config.yml").read_text())
    assert pub_cfg["published"]["model"] == "model.zip"
    assert (tmp_path / "pub" / "eval" / "evaluations.npz").is_file()
    # --selection adds the ranges the model was chosen on by hand (joined where they touch)
    publish(run, tmp_path / "pub2", which="final", selection=[(7, 9), (9, 12)])
    seeds = yaml.safe_load((tmp_path / "pub2" / "config.yml").read_text())["meta"]["seeds"]
    assert seeds == {"train": [[3, 4]], "selection": [[7, 12], [100003, 100004]]}
    from train.publish import main as publish_main

    with pytest.raises(SystemExit) as exc:
        publish_main([str(run), str(tmp_path / "pub3"), "--selection", "12:5"])
    assert exc.value.code == 2 and not (tmp_path / "pub3").exists()


def test_actor_warmup_trains_the_critic_only(tmp_path):
    """During ``actor_warmup`` the actor keeps its initial weights; the critic moves."""
    from baselines.sb3 import algo_class
    from train.callbacks import FreezeActor
    from train.trainer import sb3_kwargs

    cfg = smoke_config(tmp_path, "sac", "residual", timesteps=300)
    venv = build_vec_env(cfg, 1, 0, None, normalize_training=True, subproc=False)
    model = algo_class("sac")(cfg.policy, venv, seed=0, **sb3_kwargs(cfg, 4))
    actor0 = {k: v.clone() for k, v in model.actor.state_dict().items()}
    critic0 = {k: v.clone() for k, v in model.critic.state_dict().items()}
    model.learn(300, callback=FreezeActor(300))
    for k, v in model.actor.state_dict().items():
        assert torch.equal(v, actor0[k]), k
    assert any(not torch.equal(v, critic0[k]) for k, v in model.critic.state_dict().items())
    assert all(p.requires_grad for p in model.actor.parameters())  # released at the end
    model.learn(150, reset_num_timesteps=False)
    assert any(not torch.equal(v, actor0[k]) for k, v in model.actor.state_dict().items())


def test_native_vector_env_trains_exactly_as_sb3_s_dummy_vec_env(tmp_path):
    """The default ``vec_env="native"`` (slungenv's vector env, worlds in 2 processes) sees the
    same episodes as SB3's DummyVecEnv around single envs: the trained weights are bitwise
    equal, and so are the normalisation statistics."""
    weights, stats = {}, {}
    for vec in ("native", "dummy"):
        cfg = build_config(
            "ppo",
            HOVER,
            str(tmp_path / vec),
            timesteps=256,
            seed=5,
            env_kwargs={**SHORT, "action_mode": "ctbr"},
            hyperparams={**SMOKE["ppo"], "normalize": True},
            n_envs=2,
            vec_env=vec,
            eval_freq=0,
            progress_bar=False,
            threads=1,
        )
        assert cfg.vec_env == vec
        train(cfg)
        out = Path(cfg.out)
        weights[vec] = SB3Policy.load(out).model.policy.state_dict()
        with open(out / "model_vecnormalize.pkl", "rb") as fh:
            import pickle

            stats[vec] = pickle.load(fh).obs_rms
    assert (tmp_path / "native" / "monitor" / "vec.monitor.csv").is_file()
    for k, v in weights["dummy"].items():
        assert torch.equal(v, weights["native"][k]), k
    assert np.array_equal(stats["dummy"].mean, stats["native"].mean)
    assert np.array_equal(stats["dummy"].var, stats["native"].var)
    assert TrainConfig(algo="ppo", env_id=HOVER, out="x", timesteps=10).vec_env == "native"


def test_the_periodic_evaluation_flies_no_task_pool() -> None:
    """A training task pool (env_kwargs task_pool, task_pool_seed) stays out of the periodic
    evaluation's env, which flies its selection seeds' own tasks; eval_env_kwargs can still
    set one explicitly."""
    from train.config import TrainConfig
    from train.trainer import eval_env_kwargs

    kw = {"obs_mode": "state", "task_pool": 8, "task_pool_seed": 3}
    cfg = TrainConfig(
        algo="ppo", env_id="slungenv/Waypoints-v0", out="x", timesteps=10, env_kwargs=kw,
        eval_env_kwargs={"aggressiveness": 1.0},
    )  # fmt: skip
    assert eval_env_kwargs(cfg) == {"obs_mode": "state", "aggressiveness": 1.0}
    cfg = TrainConfig(
        algo="ppo", env_id="slungenv/Waypoints-v0", out="x", timesteps=10, env_kwargs=kw,
        eval_env_kwargs={"task_pool": 2},
    )  # fmt: skip
    assert eval_env_kwargs(cfg) == {"obs_mode": "state", "task_pool": 2}
    assert cfg.env_kwargs == kw  # the training env keeps its pool


def _fake_run(folder: Path, env_id: str, k: int) -> Path:
    """A run folder with an evaluation history (3 evaluations of 2 episodes) and its env id."""
    (folder / "eval").mkdir(parents=True)
    res = np.array([[0.0, 1.0], [k, k + 1.0], [2 * k, 2 * k + 1.0]])
    np.savez(
        folder / "eval" / "evaluations.npz",
        timesteps=np.array([0, 100, 200]),
        results=res,
        ep_lengths=np.full((3, 2), 10),
        successes=np.array([[0, 0], [0, 1], [1, 1]]),
    )
    (folder / "config.yml").write_text(yaml.safe_dump({"env_id": env_id}))
    (folder / "summary.json").write_text(json.dumps({"wall_s": 60.0 * (k + 1)}))
    return folder


def test_learning_curves_read_the_runs_evaluations(tmp_path):
    # The curve is each evaluation's mean, min and max over its episodes; the figure is drawn
    # with the legend inside the panel and, past _LEGEND_INSIDE runs, beside the row.
    import matplotlib.image as mpimg

    from train.curves import _LEGEND_INSIDE, load_curve, plot_curves

    c = load_curve(_fake_run(tmp_path / "one", "slungenv/Hover-v0", 3))
    np.testing.assert_array_equal(c["mean"], [0.5, 3.5, 6.5])
    np.testing.assert_array_equal(c["low"], [0.0, 3.0, 6.0])
    np.testing.assert_array_equal(c["success"], [0.0, 0.5, 1.0])
    assert c["wall_s"] == 240.0
    few = {f"run {k}": _fake_run(tmp_path / f"a{k}", "slungenv/Hover-v0", k) for k in range(2)}
    many = {
        f"run {k}": _fake_run(tmp_path / f"b{k}", "slungenv/Hover-v0", k)
        for k in range(_LEGEND_INSIDE + 1)
    }
    for runs, name in ((few, "few.png"), (many, "many.png")):
        img = mpimg.imread(plot_curves(runs, tmp_path / name))
        assert img.shape[0] > 200 and img.shape[1] > 800  # two panels, one row
