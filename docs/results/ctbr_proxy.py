"""How well a model-based controller tracks Waypoints-v0 through the PPO's action interface.

The payload cascade (:class:`slungenv.control.PayloadController`, on the true state) flies
``slungenv/Waypoints-v0`` with ``action_mode="ctbr"``, the interface the from-scratch PPO
uses: at each control tick the collective is the cascade's ``f`` and the body-rate command
``Omega_c - k e_R`` (its rate feedforward plus attitude feedback at gain ``k`` per axis:
by default the cascade's own ``k_R / k_Omega``, about 22, 22 and 7 1/s), both through
:meth:`ActionScaling.from_rates <slungenv.envs.actions.ActionScaling.from_rates>` (clipped to
the action range). A proxy, not a tuned ctbr controller: it bounds what the interface gives a
controller that knows the model.

    python docs/results/ctbr_proxy.py --seeds 200200:200210
    python docs/results/ctbr_proxy.py --rate-max 25    # a wider rate range
    python docs/results/ctbr_proxy.py --gain 40        # one gain on every axis
    python docs/results/ctbr_proxy.py --control-freq 200 --rate-max 25   # a faster command

Prints the payload RMSE and the crash reason per episode, then the mean and the crash count.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import slungenv  # noqa: F401  (registers the envs)
from slungenv.control import PayloadController
from slungenv.control.gains import AttitudeGains
from slungenv.envs.actions import CTBR_MAX_RATE


def _range(text: str) -> range:
    lo, _, hi = text.partition(":")
    try:
        r = range(int(lo), int(hi))
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must be LO:HI, got {text!r}") from None
    if not len(r):
        raise argparse.ArgumentTypeError(f"seeds {text!r} is empty")
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--gain", type=float, default=None, help="attitude feedback k on every axis [1/s]"
    )
    ap.add_argument("--rate-max", type=float, default=None, help="roll/pitch rate range [rad/s]")
    ap.add_argument("--control-freq", type=float, default=50.0, help="control rate [Hz]")
    ap.add_argument("--aggressiveness", type=float, default=1.0)
    ap.add_argument("--seeds", type=_range, default=range(200200, 200210), help="LO:HI")
    a = ap.parse_args(argv)
    if a.gain is not None and not a.gain >= 0:
        ap.error(f"--gain must be >= 0, got {a.gain}")
    if a.rate_max is not None and not (math.isfinite(a.rate_max) and a.rate_max > 0):
        ap.error(f"--rate-max must be a finite number > 0, got {a.rate_max}")
    rates = CTBR_MAX_RATE if a.rate_max is None else (a.rate_max, a.rate_max, CTBR_MAX_RATE[2])
    env = gym.make(
        "slungenv/Waypoints-v0",
        obs_mode="state",
        action_mode="ctbr",
        control_freq=a.control_freq,
        aggressiveness=a.aggressiveness,
        ctbr_max_rate=rates,
    ).unwrapped
    sc = env.action_scaling
    ctl = PayloadController(env.params)
    g = AttitudeGains()
    k = np.asarray(g.k_R, dtype=float) / np.asarray(g.k_Omega, dtype=float)
    if a.gain is not None:
        k = np.full(3, a.gain)
    rmse, crashes = [], 0
    for seed in a.seeds:
        env.reset(seed=seed)
        ctl.reset()
        done = False
        info: dict = {}
        while not done:
            out = ctl.compute(env.world.truth, env.reference_point(), env.control_dt)
            act = sc.from_rates(out.f, out.Omega_c - k * out.e_R)
            _, _, term, trunc, info = env.step(act)
            done = term or trunc
        m = env.episode_metrics()
        rmse.append(m["payload_rmse_m"])
        crashes += info["crash_reason"] is not None
        print(
            f"seed {seed}: payload RMSE {100 * m['payload_rmse_m']:.1f} cm, crash: {info['crash_reason']}"
        )
    print(f"mean payload RMSE {100 * np.mean(rmse):.1f} cm, {crashes} crashes in {len(rmse)}")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
