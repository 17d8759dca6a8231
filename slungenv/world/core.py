"""The one closed loop: a :class:`World` is one simulated flight, stepped one control period at a
time by :func:`slungenv.flight.fly` (the expert as the commander) and by
:class:`slungenv.envs.base.SlungEnv` (a policy as the commander), so the two are equal by
construction.

A control period of :class:`World` (:meth:`World.hold`):

1. the rotor commands are held for ``n_substeps`` physics steps, or with a rate command the inner
   rate loop recomputes them at every physics step from the gyro-free body rate (the ctbr mode);
2. after every physics step: any contact ends the flight (:func:`~.metrics.crash_reason`), then
   the state source's ``sense`` hook samples the sensors due at that step;
3. at the end of the period the true state is read, and leaving the arena or the cable crossing
   an obstacle ends the flight.

At each tick the commander asks :meth:`World.estimate` what the vehicle knows (the state
source), and the tick goes into the :class:`FlightLog` (the series ``fly`` returns and the
metrics read: commands in rows preallocated for the whole flight, states kept by reference and
turned into columns on demand). :class:`ReferenceGrid` holds the task's
reference on the control grid, computed once per task.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Generator
from typing import TYPE_CHECKING, Any

import numpy as np

from slungenv.control.attitude import tilt_angle
from slungenv.control.reference import ReferencePoint, reference_table
from slungenv.estimation.estimator import PayloadEstimate
from slungenv.geometry import rotmat_to_quat
from slungenv.sim import PeriodCall, SimulationError, drive
from slungenv.state import cable_angle
from slungenv.world.metrics import (
    SLACK_TOLERANCE,
    IdentificationLog,
    crash_reason,
    end_reason,
    estimate_arrays,
    estimation_metrics,
    flight_metrics,
    identification_metrics,
    log_estimate,
)

if TYPE_CHECKING:
    from slungenv.state import SlungState
    from slungenv.tasks import Task


class ReferenceGrid:
    """The task's reference at the control ticks ``k dt``, ``k < n_grid`` (clamped to the plan:
    it holds the goal after the end). Read-only once built (tasks and grids are shared)."""

    def __init__(self, task: Task, dt: float, n_grid: int) -> None:
        self.t = np.arange(int(n_grid)) * dt
        self.flat = task.flat(self.t)
        self.x = np.ascontiguousarray(self.flat.x_L)
        self.v = np.ascontiguousarray(self.flat.v_L)
        self.a = np.ascontiguousarray(self.flat.a_L)
        self.p = np.ascontiguousarray(self.flat.p)
        self.x_Q = np.ascontiguousarray(self.flat.x_Q)
        # libm's acos per sample: numpy's SIMD arccos can differ by an ulp.
        c = np.clip(-self.p[:, 2], -1.0, 1.0).tolist()
        self.cable_angle = np.array([math.acos(v) for v in c])
        self.yaw = task.yaw
        for arr in (self.t, self.x, self.v, self.a, self.p, self.x_Q, self.cable_angle):
            arr.setflags(write=False)
        self._table: np.ndarray | None | bool = False  # not built yet

    def table(self) -> np.ndarray | None:
        """Every tick's :meth:`point` data as one read-only (n, R_SIZE) table (built on first
        use; None when the plan is not a plain table: read the points one by one)."""
        if self._table is False:
            self._table = reference_table(self.flat, self.t, self.yaw)
        return self._table

    def __len__(self) -> int:
        return len(self.t)

    def point(self, k: int) -> ReferencePoint:
        """The :class:`ReferencePoint` the controllers read at tick ``k``."""
        return ReferencePoint.from_flat(self.flat, k, t=float(self.t[k]), yaw=self.yaw)


_HOVER_GRIDS: OrderedDict[tuple[Any, ...], ReferenceGrid] = OrderedDict()
_HOVER_GRIDS_SIZE = 8


def reference_grid(task: Task, dt: float, n_grid: int) -> ReferenceGrid:
    """:class:`ReferenceGrid` ``(task, dt, n_grid)``; a hover task's is shared by every task of
    the same target, model and yaw (its reference is that constant point: the seeds differ only
    in the start), so a hover reset does not recompute the same grid (2 ms of a 2.3 ms reset)."""
    if task.trajectory is not None or task.hover_target is None:
        return ReferenceGrid(task, dt, n_grid)
    key = (tuple(task.hover_target.tolist()), task.params, task.yaw, float(dt), int(n_grid))
    grid = _HOVER_GRIDS.get(key)
    if grid is None:
        grid = _HOVER_GRIDS[key] = ReferenceGrid(task, dt, n_grid)
        while len(_HOVER_GRIDS) > _HOVER_GRIDS_SIZE:
            _HOVER_GRIDS.popitem(last=False)
    else:
        _HOVER_GRIDS.move_to_end(key)
    return grid


# name: (shape per tick, dtype)
LOG_SPEC: dict[str, tuple[tuple[int, ...], Any]] = {
    "t": ((), float),
    "x_L": ((3,), float),
    "x_L_ref": ((3,), float),
    "v_L": ((3,), float),
    "x_Q": ((3,), float),
    "x_Q_ref": ((3,), float),
    "p": ((3,), float),
    "p_ref": ((3,), float),
    "quat": ((4,), float),
    "Omega": ((3,), float),
    "cable_angle": ((), float),
    "cable_angle_ref": ((), float),
    "tilt": ((), float),
    "tension": ((), float),
    "thrust_cmd": ((4,), float),
    "thrust_actual": ((4,), float),
    "f_cmd": ((), float),
    "M_cmd": ((3,), float),
    "mode": ((), np.int8),
    "saturated": ((), bool),
    "slack": ((), bool),
    "x_L_est": ((3,), float),
}
"""The per-tick series of a flight log (``FlightResult.log``): the state at tick ``t`` before
the tick's command is applied, the reference, the command (``mode`` 1: payload cascade, 0: the
slack-cable fallback or a policy's non-expert command) and the estimate's payload position."""


class FlightLog:
    """The series of :data:`LOG_SPEC` for up to ``n`` ticks on the reference grid ``ref``, and the
    estimate series (:data:`~.metrics.EST_LOG_KEYS`) when the source has a payload estimate.

    A tick keeps references to its true state and estimate (both fresh objects that nothing
    changes later) and the commands go into preallocated rows; the columns derived from the
    states (quaternion, tilt, cable angle, ...) are computed in :meth:`arrays`, for the keys
    asked for, so logging a tick costs a few list appends."""

    _FROM_STATE = {
        "x_L": lambda s: s.x_L,
        "v_L": lambda s: s.v_L,
        "x_Q": lambda s: s.x_Q,
        "p": lambda s: s.p,
        "quat": lambda s: rotmat_to_quat(s.R),
        "Omega": lambda s: s.Omega,
        "tilt": lambda s: tilt_angle(s.R),
        "tension": lambda s: s.tension,
        "thrust_actual": lambda s: s.motor_thrusts,
    }
    _FROM_REF = {"x_L_ref": "x", "x_Q_ref": "x_Q", "p_ref": "p", "cable_angle_ref": "cable_angle"}
    _COMMAND = ("thrust_cmd", "f_cmd", "M_cmd", "saturated", "mode")

    def __init__(self, n: int, ref: ReferenceGrid) -> None:
        self.ref = ref
        self.rows = {k: np.zeros((int(n),) + LOG_SPEC[k][0], LOG_SPEC[k][1]) for k in self._COMMAND}
        # for a compiled writer of the rows (slungenv.envs.tick): thrusts, f, M, saturated, mode
        self.command_rows = tuple(self.rows[k] for k in self._COMMAND)
        self.n = 0
        self._t: list[float] = []
        self._truth: list[SlungState] = []
        self._x_L_est: list[np.ndarray] = []
        self._slack: list[bool] = []
        self.est: list[tuple[float, Any, SlungState]] = []  # log_estimate's ticks

    def state(self, k: int, t: float, truth: SlungState, est: SlungState, slack: bool) -> None:
        """Tick ``k`` (time ``t``): the true state, the estimate and whether the cable is slack."""
        if k != self.n:
            raise ValueError(f"tick {k} logged after {self.n} ticks")
        self._t.append(t)
        self._truth.append(truth)
        self._x_L_est.append(est.x_L)
        self._slack.append(slack)
        self.n = k + 1

    def command(
        self, k: int, thrusts: np.ndarray, f: float, M: np.ndarray, saturated: bool, mode: int
    ) -> None:
        """Row ``k``'s command (rotor thrusts and the wrench they make)."""
        r = self.rows
        r["thrust_cmd"][k] = thrusts
        r["f_cmd"][k] = f
        r["M_cmd"][k] = M
        r["saturated"][k] = saturated
        r["mode"][k] = mode

    def arrays(self, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """The ticks logged so far as arrays, all series of :data:`LOG_SPEC` or ``keys``."""
        n = self.n
        out: dict[str, np.ndarray] = {}
        for k in keys or LOG_SPEC:
            shape, dtype = LOG_SPEC[k]
            if k in self._COMMAND:
                out[k] = self.rows[k][:n].copy()
            elif k in self._FROM_REF:
                out[k] = np.array(getattr(self.ref, self._FROM_REF[k])[:n], dtype=dtype)
            elif k == "cable_angle":  # from the stacked directions, in one call
                out[k] = cable_angle(np.array([s.p[2] for s in self._truth], dtype=float))
            elif k in self._FROM_STATE:
                get = self._FROM_STATE[k]
                vals = [get(s) for s in self._truth]
                out[k] = np.array(vals, dtype=dtype).reshape((n,) + shape)
            else:
                vals = {"t": self._t, "slack": self._slack, "x_L_est": self._x_L_est}[k]
                out[k] = np.array(vals, dtype=dtype).reshape((n,) + shape)
        return out

    def estimate_arrays(self) -> dict[str, np.ndarray]:
        """The estimate series (empty dict without an estimator)."""
        return estimate_arrays(self.est) if self.est else {}


METRIC_KEYS = (
    "t",
    "x_L",
    "x_L_ref",
    "v_L",
    "x_Q",
    "p",
    "cable_angle",
    "cable_angle_ref",
    "tilt",
    "tension",
    "slack",
    "saturated",
    "mode",
    "x_L_est",
)
"""The series the flight and estimation metrics read."""


class World:
    """One flight in the simulator: ``sim`` on ``task``'s obstacles, seen through ``source``.

    Args:
        sim: the :class:`~slungenv.sim.Simulator` (reset by :meth:`reset`).
        task: the task (start, obstacles, scoring).
        source: the state source (:mod:`.sources`), reset with the flight's Generator.
        control_dt: the control period; a whole number of physics steps.
        n_ticks: the most ticks the flight can last (the log's size).
        ref: the reference grid (at least ``n_ticks`` ticks).
    """

    def __init__(
        self, sim: Any, task: Task, source: Any, control_dt: float, n_ticks: int, ref: ReferenceGrid
    ) -> None:
        n_sub = int(round(control_dt / sim.dt))
        if n_sub < 1 or abs(n_sub * sim.dt - control_dt) > 1e-9:
            raise ValueError(
                f"the control period {control_dt} s must be a whole number of physics "
                f"steps of {sim.dt} s"
            )
        if len(ref) < n_ticks:
            raise ValueError(f"the reference grid has {len(ref)} ticks, the flight {n_ticks}")
        self.sim, self.task, self.source, self.ref = sim, task, source, ref
        if tuple(task.obstacles) != sim.obstacles:  # the end state's crash test is the sim's
            raise ValueError("the task's obstacles must be those the simulator was built with")
        self.control_dt = float(control_dt)
        self.n_substeps = n_sub
        self.n_ticks = int(n_ticks)
        self._sense = getattr(source, "sense", None)  # optional per-physics-step hook
        # ... and its form for a period stepped in one call, from the period's recorded rows
        self._sense_recorded = getattr(source, "sense_recorded", None)
        self.log = FlightLog(n_ticks, ref)
        self.id_log: IdentificationLog | None = None  # with a source that feeds an identifier
        self.cable_length = math.nan  # of the current state (the slack test reads it)
        self.truth: SlungState | None = None
        self.fresh = False  # whether the last period ended with a finite state read
        self.crash: tuple[str, float] | None = None
        self.ticks = 0

    def reset(self, start: SlungState, rng: np.random.Generator) -> SlungState:
        """Put the vehicle at ``start`` and give the source the flight's Generator."""
        self.truth = self.sim.reset(start)
        self.log = FlightLog(self.n_ticks, self.ref)
        self.cable_length = self.sim.cable_length_now
        self.source.reset(self.sim, self.task, rng)
        idf = getattr(self.source, "identifier", None)
        self.id_log = None if idf is None else IdentificationLog(self.n_ticks)
        self.fresh = True
        self.crash = None
        self.ticks = 0
        return self.truth

    # ------------------------------------------------------------------ a tick
    def estimate(self, last: Any) -> SlungState:
        """What the vehicle knows at the current tick (``last``: the previous tick's command,
        a :class:`~slungenv.control.ControlOutput` or None); logs the tick's state row."""
        k = self.ticks
        t = float(self.ref.t[k])
        truth = self.truth
        est = self.source(self.sim, truth, last, t)
        self.log.state(k, t, truth, est, self.slack)
        pe = getattr(self.source, "estimate", None)
        if isinstance(pe, PayloadEstimate):
            log_estimate(self.log.est, pe, truth, t)
        if self.id_log is not None:
            self.id_log.record(k, self.source.identifier)
        return est

    def hold(
        self, thrusts: np.ndarray | None = None, rates: tuple[float, Any, Any] | None = None
    ) -> tuple[np.ndarray, bool]:
        """Run one control period (:meth:`Simulator.step_period
        <slungenv.sim.Simulator.step_period>`, one compiled call): hold ``thrusts`` [N], or with
        ``rates = (f, Omega_c, rate_loop)`` let the ctbr rate loop turn the collective ``f`` and
        body-rate command into rotor thrusts at every physics step. The source senses every
        step: from the period's recorded rows (``sense_recorded``), else after each step
        (``sense``). Returns the last rotor command sent
        and whether the rate loop saturated. Sets :attr:`crash` (reason, time) when the flight
        ends. :attr:`truth` is the state at the end of the period (after a contact: at the
        physics step of the contact) and :attr:`fresh` True, unless the period ended in a
        simulator failure or a non-finite state (then :attr:`truth` stays the last finite one
        and :attr:`fresh` is False)."""
        return drive(self.hold_steps(thrusts, rates))

    def hold_steps(
        self, thrusts: np.ndarray | None = None, rates: tuple[float, Any, Any] | None = None
    ) -> Generator[PeriodCall, tuple[int, int], tuple[np.ndarray, bool]]:
        """:meth:`hold` as a generator that yields the period's compiled call
        (:meth:`Simulator.period_call <slungenv.sim.Simulator.period_call>`, or with per-step
        sensing :meth:`~slungenv.sim.Simulator.period_steps`, which runs its steps itself): a
        vector env runs its worlds' calls together."""
        sim, n = self.sim, self.n_substeps
        recorded = self._sense_recorded
        period, error = None, None
        try:
            if recorded is not None:  # one compiled call, then the sensing from its rows
                call = sim.period_call(n, thrusts, rates=rates, record=True, read_state=True)
                steps, status = yield call
                period = sim.period_end(call, steps, status)
                recorded(sim, period.readouts)
            elif self._sense is None:  # one compiled call
                call = sim.period_call(n, thrusts, rates=rates, read_state=True)
                steps, status = yield call
                period = sim.period_end(call, steps, status)
            else:  # sensing after every step, with the data at that step
                period = yield from sim.period_steps(
                    n, thrusts, rates=rates, after_step=self._sense, read_state=True
                )
        except SimulationError as exc:  # what was sensed before the step that raised
            if recorded is not None and exc.readouts is not None:
                recorded(sim, exc.readouts)
            error = exc
        return self._end_period(period, error, thrusts, rates)

    def finish_period(
        self, call: PeriodCall, steps: int, status: int, thrusts: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """:meth:`hold` of ``thrusts`` for a caller that ran the period's call itself:
        ``call`` from ``sim.period_call(n_substeps, thrusts, read_state=True)``, run with this
        outcome (a source that senses during the period cannot be run this way)."""
        if self._sense is not None or self._sense_recorded is not None:
            raise ValueError("finish_period: the state source senses during the period")
        try:
            period, error = self.sim.period_end(call, steps, status), None
        except SimulationError as exc:
            period, error = None, exc
        return self._end_period(period, error, thrusts, None)

    def book_period(self, state: SlungState, cable_length: float) -> None:
        """A tick whose period ran elsewhere and ended cleanly (all its steps, no crash of its
        end state, :mod:`slungenv.world.expert`): ``state`` and its ``cable_length`` are the
        flight's now, as :meth:`hold` would leave them."""
        self.ticks += 1
        self.truth, self.fresh, self.cable_length = state, True, float(cable_length)
        self.crash = None

    def _end_period(
        self,
        period: Any,
        error: SimulationError | None,
        thrusts: np.ndarray | None,
        rates: tuple[float, Any, Any] | None,
    ) -> tuple[np.ndarray, bool]:
        """The tick after its period (:meth:`hold_steps`): the crash, the state, the count."""
        sim = self.sim
        crash = None
        sat = False
        u = thrusts
        if error is not None:
            crash = (f"simulation error: {error}", sim.time)
            if rates is not None:  # the rate loop's last command, else the collective split
                u = error.thrusts if error.thrusts is not None else np.full(4, float(rates[0]) / 4)
        else:
            if rates is not None:
                u, sat = period.thrusts, period.saturated
            if period.contact:  # the contacts of the step that stopped the period
                crash = (crash_reason(sim), sim.time)
        self.ticks += 1
        self.fresh = False
        if error is None:  # after a contact too: the state at the contact is the last one
            truth, length = period.state, period.cable_length
            if truth is None:  # ended on a contact: read now
                truth, length = sim.state, sim.cable_length_now
            if crash is None:  # the end state's contacts, arena, obstacles (its period's test)
                reason = end_reason(sim, period.end, sim.obstacles)
                if reason:
                    crash = (reason, sim.time)
            x = truth.x_L
            if math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2]):
                self.truth, self.fresh = truth, True
                self.cable_length = length
        self.crash = crash
        return np.asarray(u, dtype=float), sat

    @property
    def slack(self) -> bool:
        """Whether the cable of the current state is slack: shorter than the simulated vehicle's
        ``l`` (a randomised one's drawn length) by more than :data:`~.metrics.SLACK_TOLERANCE`."""
        return self.cable_length < self.sim.params.l - SLACK_TOLERANCE

    @property
    def done(self) -> bool:
        """The flight crashed or used all its ticks."""
        return self.crash is not None or self.ticks >= self.n_ticks

    # ------------------------------------------------------------------ scoring
    def metrics(self, controller: str, seed: int, control_freq: float) -> dict[str, Any]:
        """The flight metrics (:func:`~.metrics.flight_metrics`), the estimator's ``est_*``
        metrics and the source's diagnostics, for the ticks so far."""
        log = self.log.arrays(METRIC_KEYS)
        m = flight_metrics(
            self.task,
            log,
            self.crash,
            controller,
            seed,
            control_freq,
            self.sim.dt,
            getattr(self.source, "name", type(self.source).__name__),
        )
        est = self.log.estimate_arrays()
        if est:
            m.update(estimation_metrics(log, est))
        if self.id_log is not None:
            ids = self.id_log.arrays(self.log.n)
            m.update(identification_metrics(log["t"], ids, self.sim.params))
        diag = getattr(self.source, "diagnostics", None)
        if callable(diag):
            m.update(diag())
        return m


__all__ = ["LOG_SPEC", "METRIC_KEYS", "FlightLog", "ReferenceGrid", "World", "reference_grid"]
