"""The sensing loop of a flight: sensors at their own rates -> filters -> the controller's state.

:class:`EstimatorSource` is a :class:`slungenv.world.sources.StateSource` (``fly(state_source="ekf")``
or ``"image"``): IMU, motion-capture pose and the downward camera, a
:class:`~slungenv.estimation.vehicle.VehicleFilter` for the quadrotor's position and velocity and
the :class:`~slungenv.estimation.PayloadEstimator` (cable constraint + EKF) for the payload. The
controller gets :meth:`~slungenv.estimation.PayloadEstimate.as_state`; the flight's metrics
always score the true state.

Camera paths:

* ``"geometry"`` (``ekf``): the true tag centre projected through the default fisheye calibration,
  with pixel noise, outliers, random and forced dropouts and latency
  (:meth:`~slungenv.sensors.CameraSensor.capture_geometry`);
* ``"image"``: MuJoCo renders of the ``downward`` camera (752 x 480 px by default) through the
  real :class:`~slungenv.sensors.TagDetector`, and the pinhole calibration of that camera built
  from the simulator's own field of view (:meth:`Simulator.camera_fovy
  <slungenv.sim.Simulator.camera_fovy>`, i.e. the ``camera_fovy`` the
  :class:`~slungenv.sim.Simulator` was created with), so the two always agree.

Schedule (defaults: physics 1 kHz, IMU 500 Hz, pose 200 Hz, camera 30 Hz + 30 ms, control 100 Hz).
The world (:class:`slungenv.world.core.World`, for ``fly`` and the envs) calls
:meth:`EstimatorSource.sense` after every physics step, or hands it a recorded period's
readouts (:attr:`EstimatorSource.sense_recorded`: the same samples); a sensor samples at the first physics step at or after each of its sample times (IMU every 2 ms,
pose every 5 ms, camera exposures at k/30 s rounded up to the 1 ms step, stamped with that step's
time, the time of the state imaged). Samples are buffered; at each control tick ``t`` the source
replays them in time order:

1. IMU sample at ``t_i``: the attitude is the latest pose attitude propagated with the gyro
   (trapezoidal rate) to ``t_i``; the vehicle filter predicts with the accelerometer (trapezoidal
   world acceleration);
2. pose sample at ``t_i``: vehicle-filter update with its position and velocity; the attitude
   is reset to the measured one (or moved towards it, with ``attitude_gain < 1``);
3. at each IMU sample the payload estimator is stepped: the EKF predicts to ``t_i`` (so it
   predicts at the IMU rate) with the collective of the rotor commands sent at the previous tick
   (through the motor-lag model), the attitude and gyro rate above, and fuses the camera
   detections that have *arrived* by ``t_i`` (latency compensation replays them at their
   exposure time; without it they are applied at ``t_i`` as if current).

Cost: :meth:`~EstimatorSource.sense` compares the step's time with the earliest next sample time
of the three sensors and returns at once below it (half the physics steps by default); a step
with a sample due buffers the *true* readings (one row per physics step: gyro and specific force,
the pose) and the camera exposes at once. At the tick, :func:`replay_kernel` replays the rows in
one compiled call: each sensor's noise (its draws taken for all its samples at once, the same
numbers as per sample: one stream per sensor), the attitude propagation and world acceleration
(``_imu_kernel``), the vehicle filter, the motor-lag thrust, the EKF predictions and the
identifier's mass samples (:func:`~slungenv.estimation.identification.imu_mass_sample_kernel`,
after each step's prediction). It returns to Python only where Python objects act: a step at
which camera detections have arrived (the estimator fuses them,
:meth:`~slungenv.estimation.PayloadEstimator.after_predict`), every step while an estimator
prior waits for the filter's start, and the complementary filter's attitude blend; then it
resumes. The trajectories are bitwise those of the per-sample Python loop it replaced
(``tests/fixtures``, and a test against the public per-sample APIs).

A loop that does not call :meth:`~EstimatorSource.sense` (the Gymnasium envs step the physics of
a control period in one call) gets every sensor sampled at the control ticks only, so at most at
the control rate: same filters, coarser inputs.

What is simplified, honestly: the attitude comes from the pose sensor (its noise is white per
sample, :mod:`slungenv.sensors.pose`; an optional complementary filter with the gyro,
``attitude_gain``, is off by default, see :data:`ATTITUDE_GAIN`); the thrust the EKF sees is the
commanded collective through a first-order lag model (not measured rotor speeds); the camera's
exposure is instantaneous (no rolling shutter or motion blur) and the rendered image sees a tag
without shadows by default (``shadows=False``, 5x cheaper on software OpenGL), sampled once at
each pixel centre (:data:`IMAGE_RENDER_SAMPLES`: no anti-aliasing, half the cost); the detector runs
inside the loop (its computing time does not delay anything beyond the fixed ``latency_s``).

Randomness: ``reset`` receives the flight's Generator and spawns one child stream per sensor
(camera, IMU, pose), so the noise each sensor draws is independent of the others' schedules and
of the estimator's settings (e.g. latency compensation on and off see the same noise streams).
The IMU and pose noise of the samples since the last tick is drawn at the tick, all at once (the
same numbers, in each stream's order), so between ticks the sensors' biases
(:attr:`Imu.gyro_bias <slungenv.sensors.Imu.gyro_bias>`) are those of the last tick. The loop's
settings (``attitude_gain``, ``vehicle_filter``, the filters' noise) are read at every tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numba
import numpy as np

from slungenv.estimation.ekf import EkfNoise
from slungenv.estimation.estimator import PayloadEstimate, PayloadEstimator
from slungenv.estimation.identification import (
    A_N,
    PayloadIdentifier,
    imu_mass_sample_kernel,
)
from slungenv.estimation.kernels import (
    PREDICT_EARLIER,
    PREDICT_NOT_FINITE,
    PREDICT_OK,
    PREDICT_SAME_TIME,
    ekf_predict,
    thrust_lag,
    vehicle_predict_state,
    vehicle_update_state,
)
from slungenv.estimation.vehicle import VehicleFilter, VehicleFilterNoise
from slungenv.fma import dot3
from slungenv.geometry import logm_so3, propagate_attitude_kernel
from slungenv.sensors.camera import DEFAULT_CALIBRATION, CameraCalibration
from slungenv.sensors.imu import IMU_DRAWS, Imu, ImuNoise, imu_sample_kernel
from slungenv.sensors.measurement import CameraSensor, check_windows
from slungenv.sensors.pose import POSE_DRAWS, PoseNoise, PoseSensor, pose_sample_kernel
from slungenv.sensors.schedule import ns_time, schedule_due
from slungenv.sim import READ_GYRO, READ_R, READ_T, READ_VQ, READ_XL, READ_XQ
from slungenv.state import SlungState

ATTITUDE_GAIN = 1.0
"""Default complementary-filter gain per pose sample: 1, the mocap attitude as it comes.

Filtering it with the gyro (gain 0.1 ... 0.02, time constants 50-250 ms) makes the *estimate*
better (cable-direction error 0.150 -> 0.114-0.123 deg, relative position 1.57 -> 1.20-1.29 mm,
mean of 4 swing seeds) but the *closed loop* worse (payload error 1.46 -> 1.63-2.09 mm): the
filter turns the white attitude error into a slow one, which the payload loop follows instead of
averaging it out; the low-frequency error is what the tracking error is made of."""

CAMERA_PATHS = ("geometry", "image")
"""Valid ``camera`` values of :class:`EstimatorSource`."""

IMAGE_SIZE = (752, 480)
"""Rendered image size of the ``"image"`` path [px] (the default sensor's size)."""

IMAGE_RENDER_SAMPLES = 0
"""Anti-aliasing samples per pixel of the ``"image"`` path's renders: 0, one sample at each
pixel centre. On llvmpipe a 752 x 480 frame costs less than half of MuJoCo's default 4 samples
(10.2 against 22.8 ms), and the detector's sizes are better on it: over 300 frames (poses as
in ``tests/test_tag_size.py``) the outer semi-major axis error is +0.04 +- 0.09 px (4 samples:
-0.09 +- 0.13 px) and the uncalibrated range -0.2 % +- 0.9 % (+1.4 % +- 1.6 %); the centre's
error grows from 0.155 to 0.187 px RMS, far below the EKF's 1 mm floor at the hover range
(:data:`IMAGE_EKF_NOISE`). On 300 other poses: +0.04 +- 0.10 px, +0.0 % +- 1.0 %, centre 0.131
-> 0.159 px RMS. ``python docs/results/camera_renders.py --seed 123`` (and ``--seed 777``)."""

FLIGHT_EKF_NOISE = EkfNoise(accel_psd=3e-5, position_floor=1e-4)
"""The payload EKF's noise model in flights with the default sensors. The process model is
nearly exact here (same taut-cable dynamics, thrust through the known motor lag, attitude at the
IMU rate), so the white-acceleration PSD only has to cover the attitude noise entering the thrust
direction and closed-loop effects: 3e-5 1/s^3 gives a mean NEES of 3.5 over 20 seeded swing
flights (95 % band of the 20-run mean [2.86, 5.33]); 1e-5 gives 5.3, 1e-4 2.8 and 0.5 (the
EKF's default, tuned on open-loop flights with tick-rate inputs) about 1.1, with the closed-loop
payload error insensitive to it (1.66-1.71 mm mean over 20 seeds for 1e-5 ... 1e-4, 14 mm at
0.5 on seed 0). ``position_floor`` 0.1 mm: the geometric camera path has no detector bias."""

IMAGE_EKF_NOISE = EkfNoise(accel_psd=3e-5, position_floor=1e-3)
"""The same for the image path, with a 1 mm floor for the detector's sub-pixel error."""

ROBUST_EKF_NOISE = EkfNoise(accel_psd=0.1, position_floor=1e-3)
"""For a vehicle that differs from the estimator's model (domain randomisation, real hardware).
The small PSD above trusts the model: with the EKF's ``m_Q`` 10 % off, the swing on seed 0 loses
track (payload error 24-48 cm) at 1e-3 and below; at 0.1 it flies with 11 mm (2.1 mm with the
exact model, NEES 1.4: pessimistic there)."""


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _imu_kernel(
    R, reading, gyro_prev, mean_gyro, h, r, lever, g, acc_prev, mean_acc, R_out, a_out, u_out
):
    """One IMU sample of the replay (:func:`replay_kernel`) for the reading ``(gyro, acc)`` (6 numbers, as
    :meth:`~slungenv.sensors.Imu.reading` returns it): the attitude ``R expm(w h)`` with ``w``
    the gyro rate (trapezoidal, ``(gyro + gyro_prev) / 2``, with ``mean_gyro``; ``R`` unchanged
    for ``h <= 0``), the world acceleration ``a = R (acc - gyro x (gyro x r)) - g e3`` of the
    centre of mass at that attitude (the lever-arm term only with ``lever``) and the vehicle
    filter's input over the interval, ``(a + acc_prev) / 2`` with ``mean_acc``, else ``a``.

    Writes ``R'``, ``a`` and the input into ``R_out``, ``a_out`` and ``u_out`` (no arrays to box
    on return); ``R_out`` may be ``R`` and ``a_out`` may be ``acc_prev``: every input is read
    before the outputs are written."""
    if h > 0.0:
        w = np.empty(3)
        for i in range(3):
            w[i] = 0.5 * (reading[i] + gyro_prev[i]) if mean_gyro else reading[i]
        Rn = propagate_attitude_kernel(R, w, h)
    else:
        Rn = R.copy()
    f0, f1, f2 = reading[3], reading[4], reading[5]
    if lever:
        w0, w1, w2 = reading[0], reading[1], reading[2]
        c0 = w1 * r[2] - w2 * r[1]  # gyro x r
        c1 = w2 * r[0] - w0 * r[2]
        c2 = w0 * r[1] - w1 * r[0]
        f0 -= w1 * c2 - w2 * c1
        f1 -= w2 * c0 - w0 * c2
        f2 -= w0 * c1 - w1 * c0
    a = np.empty(3)
    for i in range(3):  # R f in the order of the numpy (OpenBLAS gemv) product it replaces
        a[i] = dot3(Rn[i, 1], Rn[i, 0], Rn[i, 2], f1, f0, f2)
    a[2] -= g
    u = np.empty(3)
    for i in range(3):
        u[i] = 0.5 * (a[i] + acc_prev[i]) if mean_acc else a[i]
    for i in range(3):
        for j in range(3):
            R_out[i, j] = Rn[i, j]
        a_out[i] = a[i]
        u_out[i] = u[i]


# Layout of the loop's float state (EstimatorSource._ls): the attitude estimate R (row-major),
# the last gyro reading, the world acceleration at the last IMU sample, the vehicle filter's
# input of the current sample, the last pose sample's x_Q and v_Q, the attitude's time, the last
# step's time, the x_Q, v_Q of the last step (the estimate's), the current IMU reading and pose
# attitude (scratch, kept for a resumed row).
LS_R, LS_GYRO, LS_ACC, LS_AIN, LS_PX, LS_PV = 0, 9, 12, 15, 18, 21
LS_TATT, LS_TEST, LS_XV, LS_READ, LS_RM, LS_SIZE = 24, 25, 26, 32, 38, 47
# Flags (EstimatorSource._lf): has R, gyro, acceleration, pose, a step.
LF_R, LF_GYRO, LF_ACC, LF_POSE, LF_STEP = 0, 1, 2, 3, 4
# Rows of the samples buffered since the last tick (EstimatorSource._rows): time, IMU sampled,
# pose sampled, the true gyro and specific force, the true x_Q, v_Q, R (row-major).
ROW_T, ROW_IMU, ROW_POSE, ROW_GYRO, ROW_ACC, ROW_XQ, ROW_VQ, ROW_R, ROW_SIZE = (
    0, 1, 2, 3, 6, 9, 12, 15, 24,
)  # fmt: skip
# Replay results: done; stopped after a step's EKF prediction (the caller finishes the step);
# stopped before a pose sample's complementary filter; before the first world acceleration; a step before any pose or IMU sample;
# an EKF prediction that failed (its code in the result); the vehicle filter out of order.
REPLAY_DONE, REPLAY_STEP, REPLAY_BLEND, REPLAY_FIRST_ACC = 0, 1, 2, 3
REPLAY_NO_SAMPLE, REPLAY_PREDICT, REPLAY_VEHICLE, REPLAY_VEHICLE_UPDATE, REPLAY_DRAWS = (
    -1, -2, -3, -4, -5,
)  # fmt: skip
_IMU_D0, _IMU_DN = IMU_DRAWS[0], IMU_DRAWS[1] - IMU_DRAWS[0]  # draws: start, count
_POSE_D0, _POSE_DN = POSE_DRAWS[0], POSE_DRAWS[1] - POSE_DRAWS[0]


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _put(dst, d0, src, s0, n):
    """``dst[d0:d0 + n] = src[s0:s0 + n]`` as a loop (slice assignments cost compile time)."""
    for i in range(n):
        dst[d0 + i] = src[s0 + i]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def record_kernel(readouts, start, rows, n_rows, imu_sched, pose_sched, cam_next, counts):
    """The IMU and pose samples of a recorded period's intermediate states (``readouts``,
    ``Simulator.step_period``; their times taken to the nanosecond grid, :func:`ns_time`) into
    the rows from ``n_rows`` on, from readout ``start`` up to the first one at which the camera
    exposes (``cam_next``): :meth:`EstimatorSource.sense` at each of those steps. ``rows`` must
    have room; ``counts`` (IMU, pose samples) is advanced. Returns ``(readout reached, rows
    used, its time)`` (the time 0 when all were read)."""
    for j in range(start, readouts.shape[0]):
        t = ns_time(readouts[j, READ_T])
        if t + 1e-9 < min(imu_sched[0], pose_sched[0], cam_next):
            continue  # no sensor due
        if t + 1e-9 >= cam_next:
            return j, n_rows, t  # the camera's exposure: the caller samples this step
        imu_due = schedule_due(imu_sched, t)
        pose_due = schedule_due(pose_sched, t)
        if not (imu_due or pose_due):
            continue
        r, o = rows[n_rows], readouts[j]
        r[ROW_T], r[ROW_IMU], r[ROW_POSE] = t, 1.0 if imu_due else 0.0, 1.0 if pose_due else 0.0
        if imu_due:
            _put(r, ROW_GYRO, o, READ_GYRO, 6)  # gyro, specific force
            counts[0] += 1
        if pose_due:
            _put(r, ROW_XQ, o, READ_XQ, 15)  # x_Q, v_Q, R
            counts[1] += 1
        n_rows += 1
    return readouts.shape[0], n_rows, 0.0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def replay_kernel(
    rows, n_rows, start, tick, f_cmd, ls, lf, cfg, draws, imu_st, pose_st, vehicle, thrust, ekf,
    ekf_par, ident,
):  # fmt: skip
    """Replay the samples buffered since the last tick (``rows[:n_rows]``, layout ``ROW_*``) and
    the tick's own step, in time order, as the module docstring says: the sensors' noise, the
    attitude and world acceleration, the vehicle filter, the lag model and the EKF predictions.
    One row is one physics step. ``start`` is ``3 * row + stage``: stage 0 begins a row, stage 1
    resumes it after the attitude blend of its pose sample, stage 2 after the first world
    acceleration (both the caller's); row ``n_rows`` is the tick's step.

    ``draws``: ``(imu, pose, used)``, the normal draws of the rows' IMU and pose samples (one
    row of ``IMU_DRAWS`` / ``POSE_DRAWS`` size each) in their streams' order, and how many of
    each were used so far (advanced in place); ``imu_st``, ``pose_st``: the sensors' state
    vectors.

    ``cfg``: IMU lever arm (3), lever flag, g, attitude gain, vehicle-filter flag, the camera's
    first arrival time, stop after every step (a prior needs it), the vehicle filter's accel
    PSD, position and velocity variances and initial velocity variance, the motor time
    constant, feed the identifier's mass estimate. ``ekf``: the EKF buffers of
    :meth:`PayloadEKF.predict_args`; ``ident``: the identifier's arrays
    (:meth:`PayloadIdentifier.sample_args`), which every step after its EKF prediction gives an
    IMU sample (:func:`~slungenv.estimation.identification.imu_mass_sample_kernel`: the
    world specific force, the mean thrust, the attitude and the filter's newest state) when
    that is on, the filter initialised and a world acceleration known; None without an
    identifier. (numba prunes the ``ident is not None`` branch of a None argument before typing,
    so the nominal path does not compile the identifier's kernels: its own signature.)

    Returns ``(status, resume, same-time predictions, mean thrust or the failing time, predict
    code)``: the caller finishes a ``REPLAY_STEP`` (measurements arrived, or ``cfg`` asks for
    every step) and applies a ``REPLAY_BLEND`` (the complementary filter) in Python, then calls
    again from ``resume``.
    """
    lever, g, k, vehicle_filter = cfg[3] != 0.0, cfg[4], cfg[5], cfg[6] != 0.0
    first_arrival, every_step = cfg[7], cfg[8] != 0.0
    accel_psd, pos_var, vel_var, init_vvar, tau = cfg[9], cfg[10], cfg[11], cfg[12], cfg[13]
    identify = cfg[14] != 0.0
    r = cfg[0:3]
    zero3 = np.zeros(3)
    same = 0
    pos = start
    while pos <= 3 * n_rows:  # row n_rows: the tick's own step, unless a sample fell on it
        i, stage = pos // 3, pos % 3
        tick_step = i == n_rows
        if tick_step:
            tr, has_imu, has_pose = tick, False, False
            step = lf[LF_STEP] == 0 or ls[LS_TEST] < tick - 1e-9
        else:
            row = rows[i]
            tr = row[ROW_T]
            tr = tick if abs(tr - tick) < 1e-9 else min(tr, tick)
            has_imu, has_pose = row[ROW_IMU] != 0.0, row[ROW_POSE] != 0.0
        reading = ls[LS_READ : LS_READ + 6]
        vin = -1  # the vehicle filter predicts once per row, with ls[vin : vin + 3]
        if stage == 0 and has_imu:  # the IMU sample
            if draws[2][0] >= draws[0].shape[0]:
                return REPLAY_DRAWS, pos, same, tr, 0
            _put(imu_st, _IMU_D0, draws[0][draws[2][0]], 0, _IMU_DN)
            draws[2][0] += 1
            imu_sample_kernel(
                row[ROW_GYRO : ROW_GYRO + 3], row[ROW_ACC : ROW_ACC + 3], imu_st, reading
            )
            if lf[LF_R]:
                R = ls[LS_R : LS_R + 9].reshape(3, 3)
                gp = ls[LS_GYRO : LS_GYRO + 3]
                acc = ls[LS_ACC : LS_ACC + 3]
                _imu_kernel(
                    R, reading, gp if lf[LF_GYRO] else zero3, lf[LF_GYRO] != 0,
                    tr - ls[LS_TATT], r, lever, g, acc, lf[LF_ACC] != 0, R, acc,
                    ls[LS_AIN : LS_AIN + 3],
                )  # fmt: skip
                if tr > ls[LS_TATT]:
                    ls[LS_TATT] = tr
                lf[LF_ACC] = 1
                vin = LS_AIN  # the vehicle filter's input over the interval
            _put(ls, LS_GYRO, reading, 0, 3)
            lf[LF_GYRO] = 1
        if stage == 0 and (has_pose or (tick_step and step)):
            # attitude (gyro) and vehicle filter (last acceleration) forward to the sample
            if lf[LF_R] and lf[LF_GYRO] and tr > ls[LS_TATT]:
                Rn = propagate_attitude_kernel(
                    ls[LS_R : LS_R + 9].reshape(3, 3), ls[LS_GYRO : LS_GYRO + 3], tr - ls[LS_TATT]
                )
                _put(ls, LS_R, Rn.reshape(9), 0, 9)
                ls[LS_TATT] = tr
            if vin < 0 and lf[LF_ACC]:  # (after an IMU sample the filter is already there)
                vin = LS_ACC  # the last acceleration
        if vin >= 0 and vehicle_predict_state(vehicle, tr, ls[vin : vin + 3], accel_psd) < 0:
            return REPLAY_VEHICLE, pos, same, tr, 0
        if stage == 0 and has_pose:  # the pose sample
            pm = np.empty(9)
            Rm = ls[LS_RM : LS_RM + 9].reshape(3, 3)
            if draws[2][1] >= draws[1].shape[0]:
                return REPLAY_DRAWS, pos, same, tr, 0
            _put(pose_st, _POSE_D0, draws[1][draws[2][1]], 0, _POSE_DN)
            draws[2][1] += 1
            pose_sample_kernel(
                row[ROW_XQ : ROW_XQ + 3], row[ROW_VQ : ROW_VQ + 3],
                row[ROW_R : ROW_R + 9].reshape(3, 3), pose_st, pm, Rm,
            )  # fmt: skip
            _put(ls, LS_PX, pm, 0, 6)  # x_Q, v_Q
            lf[LF_POSE] = 1
            if lf[LF_R] and k < 1.0:  # the blend of the attitudes: the caller's
                return REPLAY_BLEND, pos + 1, same, 0.0, 0
            _put(ls, LS_R, ls, LS_RM, 9)
            lf[LF_R] = 1
        # stage 1: the rest of the pose sample (after its attitude)
        if stage <= 1 and has_pose:
            ls[LS_TATT] = tr
            if vehicle_filter:
                code = vehicle_update_state(
                    vehicle, tr, ls[LS_PX : LS_PX + 3], ls[LS_PV : LS_PV + 3], pos_var,
                    vel_var, init_vvar,
                )  # fmt: skip
                if code < 0:
                    return REPLAY_VEHICLE_UPDATE, pos, same, tr, 0
            if lf[LF_ACC] == 0 and lf[LF_GYRO] and has_imu:  # the first world acceleration:
                return REPLAY_FIRST_ACC, 3 * i + 2, same, 0.0, 0  # the caller's (once a flight)
        # stage 2: the step
        pos = 3 * (i + 1)  # the next row
        if not tick_step:
            step = has_imu and lf[LF_R] != 0
        if step:  # the estimator's step up to the EKF prediction (after_predict: the rest)
            if lf[LF_R] == 0 or lf[LF_GYRO] == 0 or lf[LF_POSE] == 0:
                return REPLAY_NO_SAMPLE, pos, same, 0.0, 0
            # the estimate's x_Q, v_Q: the vehicle filter's, else the last pose sample's
            if vehicle_filter and not math.isnan(vehicle[0]):
                _put(ls, LS_XV, vehicle, 1, 6)
            else:
                _put(ls, LS_XV, ls, LS_PX, 6)
            f = thrust_lag(thrust, tr, f_cmd, tau)  # the mean thrust of the lag model
            code = ekf_predict(
                ekf[0], ekf[1], ekf[2], ekf[3], ekf[4], ekf[5], ekf[6], ekf[7], tr, f,
                ls[LS_R : LS_R + 9].reshape(3, 3), ls[LS_GYRO : LS_GYRO + 3],
                ekf_par[0], ekf_par[1], ekf_par[2], ekf_par[3], ekf_par[4],
            )  # fmt: skip
            if code != PREDICT_OK and code != PREDICT_SAME_TIME:
                return REPLAY_PREDICT, pos, same, tr, code
            ls[LS_TEST] = tr
            lf[LF_STEP] = 1
            if code == PREDICT_SAME_TIME:
                same += 1
            if ident is not None:  # (pruned at compile time for None)
                e = ekf[7][1]
                if identify and lf[LF_ACC] and e > ekf[7][0] and ekf[6][e - 1]:
                    s_w = np.empty(3)  # the specific force: the acceleration plus g e3
                    s_w[0], s_w[1], s_w[2] = ls[LS_ACC], ls[LS_ACC + 1], ls[LS_ACC + 2] + g
                    x = ekf[4][e - 1]
                    imu_mass_sample_kernel(
                        ident[0], ident[1], ident[2][A_N], ident[3], tr, f,
                        ls[LS_R : LS_R + 9].reshape(3, 3), s_w, x[0:3], x[3:6], ekf[5][e - 1],
                    )  # fmt: skip
            if every_step or tr + 1e-9 >= first_arrival:
                return REPLAY_STEP, pos, same, f, code
    return REPLAY_DONE, pos, same, 0.0, 0


class EstimatorSource:
    """Sensors, vehicle filter and payload estimator as a flight state source (module docstring).

    Args:
        camera: ``"geometry"`` (projected tag centre, fisheye) or ``"image"`` (renders + detector).
        calibration: camera calibration (timing, noise); default the fisheye
            :data:`~slungenv.sensors.DEFAULT_CALIBRATION`, or for ``"image"`` the pinhole of the
            simulator's downward camera at ``image_size`` (an explicit one must describe that
            camera).
        imu_noise, pose_noise: sensor models (defaults: the sensors' defaults).
        ekf_noise: the payload EKF's noise model (default :data:`FLIGHT_EKF_NOISE`, or
            :data:`IMAGE_EKF_NOISE` for ``"image"``; :data:`ROBUST_EKF_NOISE` after
            :meth:`set_randomization`).
        vehicle_noise: the vehicle filter's noise (default matched to the sensors); ignored
            without ``vehicle_filter``.
        latency_compensation: replay late camera detections at their exposure time.
        vehicle_filter: filter x_Q, v_Q with the accelerometer (else the raw pose sample).
        image_size: rendered image size of the ``"image"`` path [px].
        dropouts: forced camera dropout windows ``[(t0, t1), ...]`` [s].
        shadows: render shadows on the ``"image"`` path.
        attitude_gain: complementary-filter gain per pose sample, in (0, 1]: the attitude is the
            gyro-propagated one moved this fraction of the way to each mocap attitude (1: the raw
            mocap attitude). Unless ``ekf_noise`` is given, the EKF's ``attitude_sigma`` is set
            to the filter's steady-state error (:meth:`attitude_sigma`).
    """

    def __init__(
        self,
        camera: str = "geometry",
        *,
        calibration: CameraCalibration | None = None,
        imu_noise: ImuNoise | None = None,
        pose_noise: PoseNoise | None = None,
        ekf_noise: EkfNoise | None = None,
        vehicle_noise: VehicleFilterNoise | None = None,
        latency_compensation: bool = True,
        vehicle_filter: bool = True,
        image_size: tuple[int, int] = IMAGE_SIZE,
        dropouts: Sequence[tuple[float, float]] = (),
        shadows: bool = False,
        attitude_gain: float = ATTITUDE_GAIN,
    ) -> None:
        if camera not in CAMERA_PATHS:
            raise ValueError(f"unknown camera path {camera!r}; valid: {', '.join(CAMERA_PATHS)}")
        if calibration is not None and not isinstance(calibration, CameraCalibration):
            raise TypeError(
                f"calibration must be CameraCalibration, got {type(calibration).__name__}"
            )
        self.camera = camera
        self.name = "ekf" if camera == "geometry" else "image"
        self.calibration = calibration
        self.imu_noise = ImuNoise() if imu_noise is None else imu_noise
        self.pose_noise = PoseNoise() if pose_noise is None else pose_noise
        default_ekf = FLIGHT_EKF_NOISE if camera == "geometry" else IMAGE_EKF_NOISE
        self._ekf_given = ekf_noise is not None
        self._ekf_default = default_ekf
        self.ekf_noise = default_ekf if ekf_noise is None else ekf_noise
        for name, v, cls in (
            ("imu_noise", self.imu_noise, ImuNoise),
            ("pose_noise", self.pose_noise, PoseNoise),
            ("ekf_noise", self.ekf_noise, EkfNoise),
        ):
            if not isinstance(v, cls):
                raise TypeError(f"{name} must be {cls.__name__}, got {type(v).__name__}")
        self.vehicle_noise = vehicle_noise
        self.latency_compensation = bool(latency_compensation)
        self.vehicle_filter = bool(vehicle_filter)
        try:
            w, h = (int(v) for v in image_size)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"image_size must be (width, height), got {image_size!r}") from exc
        if w <= 0 or h <= 0:
            raise ValueError(f"image_size must be positive, got {image_size!r}")
        self.image_size = (w, h)
        self.dropouts = check_windows(dropouts, "dropouts")
        self.shadows = bool(shadows)
        if isinstance(attitude_gain, bool) or not (
            isinstance(attitude_gain, (int, float)) and 0 < attitude_gain <= 1
        ):
            raise ValueError(f"attitude_gain must be in (0, 1], got {attitude_gain!r}")
        self.attitude_gain = float(attitude_gain)
        self.noise_scale = 1.0
        self.latency_scale = 1.0
        self.estimator: PayloadEstimator | None = None
        self.estimate: PayloadEstimate | None = None
        self.frame: np.ndarray | None = None  # the image path's latest rendered frame
        # Online m_L / l identification (the adaptive expert sets one): fed by the estimator,
        # whose cable constraint then uses the identified length.
        self.identifier: PayloadIdentifier | None = None
        self._due = -math.inf  # earliest next sample time of the three sensors (sense's gate)

    # ------------------------------------------------------------------ configuration
    def set_randomization(
        self, noise_scale: float = 1.0, latency_scale: float = 1.0, model_error: bool = True
    ) -> None:
        """Scale the sensors' noise standard deviations and the camera latency from the next
        reset; the filters keep their nominal models (the mismatch domain randomisation is for).

        A randomised vehicle differs from the nominal model the estimator is built on, so unless
        an ``ekf_noise`` was given the EKF switches to :data:`ROBUST_EKF_NOISE`;
        ``model_error=False`` says the estimator's model is right after all (the draw changed
        only what the :attr:`identifier` identifies: payload mass and cable length), and the
        EKF keeps its default noise (the robust one would throw away the identified model:
        on 6 mismatch episodes of Waypoints-v0 the adaptive expert's payload RMSE was 12-67 cm
        with it, 0.2-39 cm without).
        """
        for name, v in (("noise_scale", noise_scale), ("latency_scale", latency_scale)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.noise_scale, self.latency_scale = float(noise_scale), float(latency_scale)
        if not self._ekf_given:
            self.ekf_noise = ROBUST_EKF_NOISE if model_error else self._ekf_default

    def _calibration(self, sim: Any) -> CameraCalibration:
        if self.calibration is not None:
            return self.calibration
        if self.camera == "geometry":
            return DEFAULT_CALIBRATION
        from slungenv.model import DOWNWARD_CAMERA

        fovy = sim.camera_fovy(DOWNWARD_CAMERA)
        return CameraCalibration.pinhole(self.image_size[0], self.image_size[1], fovy)

    def attitude_sigma(self, imu: ImuNoise | None = None, pose: PoseNoise | None = None) -> float:
        """Steady-state per-axis error of the attitude given to the EKF and the controller [rad].

        Per pose sample the error obeys ``e' = (1 - k) (e + g) + k w`` with ``w`` the mocap
        noise (``sigma_a``) and ``g`` the gyro's integrated noise over a pose period
        (``sigma_g dt sqrt(m)``, ``m`` IMU samples per pose sample), hence
        ``var = (k^2 sigma_a^2 + (1 - k)^2 m (sigma_g dt)^2) / (1 - (1 - k)^2)``.
        Gyro bias is not modelled (the default IMU starts unbiased and drifts ~1e-4 rad/s).
        """
        imu = self.imu_noise if imu is None else imu
        pose = self.pose_noise if pose is None else pose
        k = self.attitude_gain
        if k >= 1.0:
            return pose.attitude_sigma
        m = imu.rate_hz / pose.rate_hz
        g2 = m * (imu.gyro_sigma * imu.dt) ** 2
        var = (k * k * pose.attitude_sigma**2 + (1 - k) ** 2 * g2) / (1 - (1 - k) ** 2)
        return float(math.sqrt(var))

    @staticmethod
    def _tag_height(sim: Any) -> float:
        """Height of the rendered tag's white top face above the payload centre [m]: the model
        stacks two thin disks on the sphere, 2 mm above ``payload_radius`` (the geometric path's
        tag centre, which :func:`~slungenv.sensors.measurement.tag_center_world` uses)."""
        return sim.tag_height

    def _scaled_sensors(
        self, calib: CameraCalibration
    ) -> tuple[CameraCalibration, ImuNoise, PoseNoise]:
        s, ls = self.noise_scale, self.latency_scale
        if s == 1.0 and ls == 1.0:
            return calib, self.imu_noise, self.pose_noise
        n, pn = self.imu_noise, self.pose_noise
        cal = replace(calib, pixel_sigma=calib.pixel_sigma * s, latency_s=calib.latency_s * ls)
        imu = n.replace(
            gyro_noise_density=n.gyro_noise_density * s,
            gyro_bias_random_walk=n.gyro_bias_random_walk * s,
            accel_noise_density=n.accel_noise_density * s,
            accel_bias_random_walk=n.accel_bias_random_walk * s,
            gyro_bias_init=n.gyro_bias_init * s,
            accel_bias_init=n.accel_bias_init * s,
        )
        pose = pn.replace(
            position_sigma=pn.position_sigma * s,
            velocity_sigma=pn.velocity_sigma * s,
            attitude_sigma=min(0.5, pn.attitude_sigma * s),
        )
        return cal, imu, pose

    # ------------------------------------------------------------------ StateSource
    def reset(self, sim: Any, task: Any, rng: np.random.Generator) -> None:
        """New sensors (child streams of ``rng``), fresh filters, on the task's vehicle."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        params = task.params
        self.params = params
        calib = self._calibration(sim)
        cam_cal, imu_noise, pose_noise = self._scaled_sensors(calib)
        cam_rng, imu_rng, pose_rng = rng.spawn(3)
        self.cam = CameraSensor(params, cam_cal, rng=cam_rng, dropouts=self.dropouts)
        self.imu = Imu(imu_noise, rng=imu_rng)
        self.pose = PoseSensor(pose_noise, rng=pose_rng)
        t0 = float(sim.time)
        self.cam.reset(t0)
        self.imu.reset(t0)
        self.pose.reset(t0)
        ekf_noise = self.ekf_noise
        if not self._ekf_given:
            ekf_noise = ekf_noise.replace(attitude_sigma=self.attitude_sigma(imu_noise, pose_noise))
        self.estimator = PayloadEstimator(
            params,
            calib,
            ekf_noise,
            latency_compensation=self.latency_compensation,
            tag_height=self._tag_height(sim) if self.camera == "image" else None,
        )
        if self.identifier is not None:
            self.identifier.reset()
            self.estimator.identifier = self.identifier
            self.estimator.set_cable_length(self.identifier.l)
        vn = self.vehicle_noise or VehicleFilterNoise.from_sensors(
            self.imu_noise, self.pose_noise, g=params.g
        )
        self.vehicle = VehicleFilter(vn)
        # The loop's state for the compiled replay (layouts LS_*, LF_*, ROW_*, replay_kernel).
        vf = self.vehicle
        self._ls = np.zeros(LS_SIZE)
        self._lf = np.zeros(5, dtype=np.int64)
        self._cfg = np.array(
            [
                *params.imu_pos, float(any(params.imu_pos)), params.g, self.attitude_gain,
                float(self.vehicle_filter), math.inf, 0.0, vf.noise.accel_psd, vf.position_var,
                vf.velocity_var, vf.init_velocity_var, self.estimator.thrust_tau, 0.0,
            ],
            dtype=float,
        )  # fmt: skip
        self._ls[LS_TATT] = t0
        self._zero3 = np.zeros(3)
        self._rows = np.zeros((16, ROW_SIZE))  # the samples since the last tick, grown if needed
        self._n_rows = 0
        self._counts = np.zeros(2, dtype=np.int64)  # IMU and pose samples in the rows
        self._hover = params.hover_thrust
        self.estimate = None
        self.frame = None
        self._update_due()

    def _update_due(self) -> None:
        # Each sensor's due(t) is False, with no side effect, exactly while t + 1e-9 is below
        # its next sample time, so below the earliest of them sense() can skip all three.
        self._due = min(self.imu.next_sample, self.pose.next_sample, self.cam.next_exposure)

    @property
    def pending_samples(self) -> list[tuple[float, str]]:
        """``(t, "imu" | "pose")`` of the samples buffered for the next tick, in time order."""
        out = []
        for row in self._rows[: self._n_rows]:
            t = float(row[ROW_T])
            out += [(t, "imu")] if row[ROW_IMU] else []
            out += [(t, "pose")] if row[ROW_POSE] else []
        return out

    def sense(self, sim: Any) -> None:
        """Sample the sensors due at the simulator's current time (call after each physics step)."""
        # Nanosecond grid: sim.time accumulates rounding (k * dt summed), while the sensor
        # schedules and dropout windows are exact decimal times.
        t = ns_time(float(sim.time))
        if t + 1e-9 < self._due:  # no sensor due: the common case, nearly free
            return
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        self._sample(sim, t, None)

    @property
    def sense_recorded(self) -> Any:
        """:meth:`_sense_recorded` for a loop that steps a control period in one recorded call
        (:meth:`Simulator.step_period <slungenv.sim.Simulator.step_period>`);
        None on the image path, whose camera renders at the exposure's own physics step, and
        when :meth:`sense` is not this class's own (taken away: sampled at ticks only; or
        overridden, which must then see every physics step)."""
        own = getattr(getattr(self, "sense", None), "__func__", None) is EstimatorSource.sense
        return self._sense_recorded if self.camera == "geometry" and own else None

    def _reserve_rows(self, k: int) -> np.ndarray:
        """The sample rows, grown (doubled at least) to hold ``k`` more."""
        rows, need = self._rows, self._n_rows + k
        if rows.shape[0] < need:
            grow = np.zeros((max(need, 2 * rows.shape[0]) - rows.shape[0], ROW_SIZE))
            self._rows = rows = np.concatenate([rows, grow])
        return rows

    def _sense_recorded(self, sim: Any, readouts: np.ndarray) -> None:
        """:meth:`sense` after each step of a recorded period, from the states of its
        ``readouts`` (``Simulator.step_period`` with ``read_state``: they end with the end
        state's row; after a contact, or before a step that raised, they stop before that
        step, which is not sensed: the flight ends there) in :func:`record_kernel`, a camera
        exposure's step in :meth:`_sample`."""
        n = len(readouts)
        self._reserve_rows(n)
        imu, pose, cam, counts = self.imu.schedule, self.pose.schedule, self.cam, self._counts
        j = 0
        while j < n:
            j, self._n_rows, t = record_kernel(
                readouts, j, self._rows, self._n_rows, imu, pose, cam.next_exposure, counts
            )
            if j < n:
                self._sample(sim, t, None, readouts[j])
                j += 1
        self._update_due()

    def _sample(
        self, sim: Any, t: float, truth: SlungState | None, readout: np.ndarray | None = None
    ) -> None:
        """Sample the sensors due at ``t``: from ``readout`` (a recorded state's row), else
        from ``truth`` (pose and camera) and ``sim``."""
        if t + 1e-9 < self._due:  # nothing due (see _update_due): e.g. a tick after sense()
            return
        imu, pose, cam = self.imu, self.pose, self.cam
        imu_due = imu.due(t)
        pose_due = pose.due(t)
        cam_due = cam.exposure_due(t)
        self._due = min(imu.next_sample, pose.next_sample, cam.next_exposure)  # _update_due
        if cam_due:
            if readout is not None:
                self._capture(
                    sim, t, readout[READ_XQ:READ_VQ], readout[READ_R:READ_XL].reshape(3, 3),
                    readout[READ_XL : READ_XL + 3],
                )  # fmt: skip
            else:
                st = sim.state if truth is None else truth
                self._capture(sim, t, st.x_Q, st.R, st.x_L)
        if not (imu_due or pose_due):
            return
        rows, n = self._rows, self._n_rows
        if n and t - rows[n - 1, ROW_T] < 1e-9:  # the same physics step as the last row: one row
            row = rows[n - 1]
        else:
            rows = self._reserve_rows(1)
            row = rows[n]
            row[ROW_T], row[ROW_IMU], row[ROW_POSE] = t, 0.0, 0.0
            self._n_rows = n + 1
        # The true readings; each sensor's noise is drawn in the replay, in its own stream's
        # order. (A sensor is due at most once per physics step: due() moves past t.)
        if imu_due:
            if readout is not None:
                row[ROW_GYRO:ROW_XQ] = readout[READ_GYRO:READ_XQ]
            else:
                sim.imu_into(row[ROW_GYRO:ROW_XQ])
            row[ROW_IMU] = 1.0
            self._counts[0] += 1
        if pose_due:
            self._counts[1] += 1
            if readout is not None:
                row[ROW_XQ:] = readout[READ_XQ:READ_XL]
            elif truth is None:
                sim.pose_into(row[ROW_XQ:])
            else:
                row[ROW_XQ:ROW_VQ] = truth.x_Q
                row[ROW_VQ:ROW_R] = truth.v_Q
                row[ROW_R:] = truth.R.reshape(9)
            row[ROW_POSE] = 1.0

    def _capture(self, sim: Any, t: float, x_Q: np.ndarray, R: np.ndarray, x_L: np.ndarray) -> None:
        """The camera exposure at ``t`` (the true pose ``x_Q``, ``R`` and payload ``x_L``)."""
        if self.camera == "geometry":
            self.cam.capture_geometry(t, x_Q, R, x_L)
            return
        image = None
        if not self.cam.forced_dropout(t):  # nothing to render in a forced window
            w, h = self.image_size
            try:
                image = sim.render(
                    "downward", width=w, height=h, shadows=self.shadows,
                    samples=IMAGE_RENDER_SAMPLES,
                )  # fmt: skip
            except ValueError:
                raise
            except Exception as exc:  # GL context errors come in several types
                raise RuntimeError(
                    f"rendering the downward camera failed ({exc}); offscreen rendering "
                    "needs MUJOCO_GL=egl (or osmesa) set before mujoco is imported"
                ) from exc
            self.frame = image
        self.cam.capture_image(t, image)

    def __call__(self, sim: Any, truth: SlungState, last: Any, t: float) -> SlungState:
        """Replay the samples since the last tick and return the estimate at ``t``."""
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        t = float(t)
        self._sample(sim, t, truth)  # what is due at the tick itself (loops without sense())
        # The collective of the rotor commands sent at the previous tick, held since then.
        # (np.sum's value: numpy adds fewer than 8 numbers in order, from the first)
        f_cmd = self._hover if last is None else float(sum(np.asarray(last.thrusts).tolist()))
        self._replay(t, f_cmd)
        ls = self._ls
        self.estimate = self.estimator.estimate(ls[LS_XV : LS_XV + 3], ls[LS_XV + 3 : LS_XV + 6])
        return self.estimate.as_state()

    # ------------------------------------------------------------------ internals
    def _replay(self, t: float, f_cmd: float) -> None:
        """The buffered rows and the tick's step through :func:`replay_kernel`; the parts it
        leaves to Python (a step with arrived detections, a step while a prior waits, the
        complementary filter) are finished here and the kernel resumed. The estimator's
        identifier gets its IMU samples inside the kernel."""
        n, self._n_rows = self._n_rows, 0
        est, cam, ls, cfg, vf = self.estimator, self.cam, self._ls, self._cfg, self.vehicle
        ekf = est.ekf
        # the settings as they are now (the kernel reads them from cfg)
        cfg[5], cfg[6] = self.attitude_gain, float(self.vehicle_filter)
        cfg[8] = float(est.prior is not None)
        idf = est.identifier  # (the one the detections' length samples go to)
        ident = None if idf is None else idf.sample_args()
        cfg[9], cfg[10], cfg[11], cfg[12] = (
            vf.noise.accel_psd, vf.position_var, vf.velocity_var, vf.init_velocity_var,
        )  # fmt: skip
        cfg[13] = est.thrust_tau
        imu, pose = self.imu, self.pose
        # Each sensor's draws for all its samples at once: the same numbers as per sample.
        n_imu, n_pose = self._counts.tolist()
        self._counts[:] = 0
        draws = (
            imu.rng.standard_normal((n_imu, _IMU_DN)),
            pose.rng.standard_normal((n_pose, _POSE_DN)),
            np.zeros(2, dtype=np.int64),
        )
        pos = 0
        while True:
            cfg[7] = cam.first_arrival
            cfg[14] = float(idf is not None and est.track_confirmed)
            buffers, par = ekf.predict_args(n + 1)
            status, pos, same, f, code = replay_kernel(
                self._rows, n, pos, t, f_cmd, ls, self._lf, cfg, draws, imu.state, pose.state,
                self.vehicle.state, est.thrust_state, buffers, par, ident,
            )  # fmt: skip
            ekf.predicted(same)
            if status == REPLAY_DONE:
                if draws[2][0] != n_imu or draws[2][1] != n_pose:  # one draw set per sample
                    raise RuntimeError(
                        f"the replay used {draws[2].tolist()} of {[n_imu, n_pose]} IMU and pose "
                        "samples"
                    )
                return
            if status == REPLAY_STEP:  # EstimatorSource's step after the prediction
                ts = float(ls[LS_TEST])
                R = ls[LS_R : LS_R + 9].reshape(3, 3).copy()
                # (the identifier's IMU sample of this step: the kernel's, before it stopped)
                est.after_predict(ts, f, R, cam.arrived(ts))
            elif status == REPLAY_FIRST_ACC:  # the centre of mass's, from this IMU reading
                _imu_kernel(
                    ls[LS_R : LS_R + 9].reshape(3, 3), ls[LS_READ : LS_READ + 6], self._zero3,
                    False, 0.0, cfg[0:3], bool(cfg[3] != 0.0), float(cfg[4]), self._zero3, False,
                    np.empty((3, 3)), ls[LS_ACC : LS_ACC + 3], ls[LS_AIN : LS_AIN + 3],
                )  # fmt: skip
                self._lf[LF_ACC] = 1
            elif status == REPLAY_BLEND:  # gyro-propagated attitude pulled towards the mocap's
                R = ls[LS_R : LS_R + 9].reshape(3, 3)
                R_m = ls[LS_RM : LS_RM + 9].reshape(3, 3)
                k = self.attitude_gain
                ls[LS_R : LS_R + 9] = propagate_attitude_kernel(R, logm_so3(R.T @ R_m), k).ravel()
            elif status == REPLAY_NO_SAMPLE:
                # Before the first pose and IMU samples (only if their rates are below the
                # control rate and the first tick is off their schedules).
                raise RuntimeError("the sensing loop has no pose or IMU sample yet")
            elif status == REPLAY_PREDICT:  # the messages of PayloadEKF.predict
                if code == PREDICT_NOT_FINITE:
                    raise ValueError("predict: t, f, R and Omega must be finite")
                if code == PREDICT_EARLIER:
                    raise ValueError(f"predict: time {f!r} precedes the last sample {ekf.t!r}")
                raise RuntimeError(f"the EKF prediction at {f!r} failed (kernels code {code})")
            elif status == REPLAY_VEHICLE:  # ... and of VehicleFilter.predict / update
                raise ValueError(f"predict: time {f!r} precedes the filter time {vf.t!r}")
            elif status == REPLAY_VEHICLE_UPDATE:
                raise ValueError(f"update at {f!r}: predict to it first (filter time {vf.t!r})")
            else:
                raise RuntimeError(f"the replay ran out of sensor draws at {f!r}")

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> dict[str, Any]:
        """Counters of the flight so far: estimator updates, rejections, camera dropouts."""
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        es, cs = self.estimator.stats, self.cam.stats
        return {
            "est_updates": es.accepted,
            "est_rejected": es.rejected,
            "est_no_solution": es.no_solution,
            "est_too_old": es.too_old,
            "est_initializations": es.initializations,
            "camera_exposures": cs.exposures,
            "camera_detections": cs.detections,
            "camera_outliers": cs.outliers,
            "camera_dropouts": dict(sorted(cs.dropped.items())),
            "camera_dropouts_total": int(sum(cs.dropped.values())),
            "latency_compensation": self.latency_compensation,
        }


__all__ = [
    "CAMERA_PATHS",
    "FLIGHT_EKF_NOISE",
    "IMAGE_EKF_NOISE",
    "IMAGE_RENDER_SAMPLES",
    "IMAGE_SIZE",
    "ROBUST_EKF_NOISE",
    "EstimatorSource",
]
