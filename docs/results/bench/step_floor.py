"""How fast a state/motors env step could be with its compiled calls and nothing else.

``python docs/results/bench/step_floor.py`` times, on ``slungenv/Hover-v0`` (state
observations, motor actions) held near hover, per control step (median of 5 repeats of 2,000):

* ``period``: the control period's compiled call alone (10 physics steps, the end state read
  and its crash test: what every env step must pay);
* ``calls``: the step's compiled calls made from a minimal Python loop (the action's clip and
  scaling, the rotor limits, the period, the reward, the observation: 8 calls on preallocated
  arrays, no per-step objects);
* ``env.step``: the env's own step, the same actions.

and prints each also as a ratio to the physics-only limit of the bench (section (a): raw
``mj_step`` of the same model). The gap between ``calls`` and ``env.step`` is the step's Python:
the state, command, period and info objects and the flight log's lists.
"""

from __future__ import annotations

import time

import gymnasium as gym
import mujoco
import numpy as np

import slungenv  # noqa: F401  (registers the envs)
from slungenv import sim as S
from slungenv.bench import physics_limit
from slungenv.envs.actions import _clip_unit, _unit_to_range, limit_thrusts
from slungenv.envs.observation import observation_row
from slungenv.envs.reward import REWARD_TERMS, step_reward


def _time(fn, reset, n: int = 2000, repeats: int = 5) -> float:
    runs = []
    for _ in range(repeats):
        reset()
        t = time.process_time()
        for _ in range(n):
            fn()
        runs.append((time.process_time() - t) / n * 1e6)
    return float(np.median(runs))


def main() -> None:
    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors").unwrapped
    env.reset(seed=0)
    sim = env.world.sim
    m, d = sim.model, sim.data
    start = mujoco.MjData(m)
    mujoco.mj_copyData(start, m, d)
    u0 = np.full(4, env.params.hover_thrust / 4)
    call = sim.period_call(env.world.n_substeps, u0, read_state=True)
    args, fin = call.args, call.args[22]
    lay, ref = env.obs_layout, env.world.ref
    ahead = np.ascontiguousarray(np.repeat(ref.x[1:2], lay.ref_samples, axis=0))  # (its shape)
    L = {k: (v.start, v.stop) for k, v in S.STATE_LAYOUT.items()}
    xl, vl, pp, pd, rr, om, vq = (
        slice(*L[k]) for k in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "v_Q")
    )
    lo, hi = env.params.thrust_min, env.params.thrust_max
    a = env.action_scaling.from_thrusts(u0)  # the hover command as an action
    c, u, uc = np.empty(4), np.empty(4), np.empty(4)
    terms, w = np.empty(len(REWARD_TERMS)), env.reward_weights.as_array()
    obs = np.empty(lay.size, np.float32)
    wp = np.empty((0, 3))

    def reset_data() -> None:
        mujoco.mj_copyData(d, m, start)

    def calls() -> np.ndarray:
        _clip_unit(a, c)
        _unit_to_range(c, lo, hi, u)
        limit_thrusts(u, lo, hi, uc)
        S.clip_into(uc, lo, hi, sim.data.ctrl)
        S.period_kernel(*args)
        b = fin
        step_reward(
            terms, w, env.control_dt, b[xl], ref.x[1], b[pp], ref.p[1], uc, lo, hi - lo, a, a,
            False, wp, 0, False, True,
        )  # fmt: skip
        observation_row(
            obs, lay.high, lay.ref_samples, b[xl], b[vl], b[vq], b[rr].reshape(3, 3), b[om],
            b[pp], b[pd], ref.x[1], ref.v[1], ref.a[1], ahead, a,
        )  # fmt: skip
        return obs.copy()

    def period() -> None:
        S.period_kernel(*args)

    def reset_env() -> None:
        env.reset(seed=0)

    def step() -> None:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=0)

    calls()
    step()
    limit = physics_limit(m, env.world.n_substeps, 2000, 5)["control_steps_per_s"]["median"]
    print(f"physics-only limit: {limit:,.0f} control steps/s ({1e6 / limit:.1f} us per step)")
    for name, fn, reset in (
        ("period", period, reset_data),
        ("calls", calls, reset_data),
        ("env.step", step, reset_env),
    ):
        us = _time(fn, reset)
        print(f"{name:10s} {us:7.1f} us CPU per step   ratio to physics {1e6 / us / limit:.3f}")


if __name__ == "__main__":
    main()
