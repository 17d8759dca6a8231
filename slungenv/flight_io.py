"""The I/O of :func:`slungenv.flight.fly`: result files, plots, video, the summary and the CLI.

``save_results`` writes ``metrics.json``, ``trajectory.npz``, ``flight.png`` (:func:`plot_flight`)
and optionally ``flight.mp4`` (:func:`write_video`); :func:`print_summary` prints the headline
metrics; :func:`add_cli` registers ``slungenv fly`` and ``slungenv demo``
(picked up by :mod:`slungenv.cli`). The loop itself is :mod:`slungenv.flight`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from slungenv.files import atomic_path, atomic_write, check_out_dir
from slungenv.flight import FlightResult, VideoError, fly
from slungenv.params import DEFAULT_PARAMS
from slungenv.provenance import provenance
from slungenv.tasks import TASK_NAMES, load_waypoints, make_task
from slungenv.world.metrics import NEES_DOF
from slungenv.world.sources import STATE_SOURCES, StateSource

if TYPE_CHECKING:
    from slungenv.model import Box


# ---------------------------------------------------------------------------- output
def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def save_results(result: FlightResult, out_dir: str | Path, video: bool = False) -> dict[str, Path]:
    """Write metrics.json, trajectory.npz, flight.png (and flight.mp4 with ``video`` and frames)
    into ``out_dir`` (created); each file is written atomically. Returns the paths by kind."""
    out = check_out_dir(out_dir)
    paths = {
        "metrics": out / "metrics.json",
        "trajectory": out / "trajectory.npz",
        "plot": out / "flight.png",
    }
    doc = {
        **_jsonable(result.metrics),
        "task_info": _jsonable(result.task.info),
        "task_description": result.task.description,
        "provenance": provenance(),
    }
    if result.task.trajectory is not None:
        doc["plan"] = _jsonable(
            {
                "waypoints": result.task.trajectory.waypoints,
                "durations": result.task.trajectory.durations,
            }
        )
    atomic_write(paths["metrics"], lambda fh: json.dump(doc, fh, indent=2, allow_nan=False))
    atomic_write(paths["trajectory"], lambda fh: np.savez_compressed(fh, **result.log), mode="wb")
    plot_flight(result, paths["plot"])
    if video:
        if not result.frames:
            raise ValueError("no video frames: fly(..., video=True) records them")
        paths["video"] = out / "flight.mp4"
        write_video(result.frames, paths["video"], result.video_fps)
    return paths


def write_video(frames: list[np.ndarray], path: str | Path, fps: float) -> None:
    """MP4 (H.264 via imageio-ffmpeg), written atomically."""
    import imageio.v2 as imageio

    with atomic_path(path) as tmp:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)


def plot_flight(result: FlightResult, path: str | Path) -> None:
    """flight.png: 3D path vs reference, cable angle, tracking error, motor thrusts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, m, task = result.log, result.metrics, result.task
    t = log["t"]
    with_est = "p_est" in log
    with_id = "m_L_est" in log
    rows = 2 + int(with_est) + int(with_id)
    fig = plt.figure(figsize=(13, 4.5 * rows))
    grid = fig.add_gridspec(rows, 6)
    ax = fig.add_subplot(grid[0, :3], projection="3d")
    ax.plot(*log["x_L_ref"].T, "k--", lw=1, label="payload plan")
    ax.plot(*log["x_L"].T, "C0", lw=1.5, label="payload")
    if with_est:
        ax.plot(*log["x_L_est"].T, "C2", lw=0.8, alpha=0.8, label="payload estimate")
    if "x_Q" in log:
        ax.plot(*log["x_Q"].T, "C1", lw=1, alpha=0.7, label="quadrotor")
    for box in task.obstacles:
        _draw_box(ax, box)
    if m["crash_time_s"] is not None:
        ax.scatter(*log["x_L"][-1], color="r", s=40, label="crash")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    src = m.get("state_source", "truth")
    ax.set_title(
        f"{task.name} / {result.controller} @ {result.control_freq:g} Hz"
        + ("" if src == "truth" else f", obs {src}")
    )
    pts = np.vstack([log["x_L"], log["x_L_ref"]] + ([log["x_Q"]] if "x_Q" in log else []))
    c, r = pts.mean(axis=0), max(0.5, float(np.ptp(pts, axis=0).max()) / 2)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))

    ax = fig.add_subplot(grid[0, 3:])
    ax.plot(t, np.degrees(log["cable_angle_ref"]), "k--", lw=1, label="plan")
    ax.plot(t, np.degrees(log["cable_angle"]), "C0", label="flown")
    if "slack" in log and log["slack"].any():
        ax.fill_between(
            t,
            0,
            1,
            where=log["slack"],
            transform=ax.get_xaxis_transform(),
            color="r",
            alpha=0.15,
            label="slack",
        )
    ax.set_ylabel("cable angle [deg]")
    ax.set_title(f"max {m['max_swing_deg']:.1f} deg (plan {m['plan_max_swing_deg']:.1f})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[1, :3])
    e = log["x_L"] - log["x_L_ref"]
    for i, a in enumerate("xyz"):
        ax.plot(t, 100 * e[:, i], lw=1, label=f"e_{a}")
    ax.plot(t, 100 * np.linalg.norm(e, axis=1), "k", lw=1.5, label="|e|")
    ax.set_ylabel("payload error [cm]")
    ax.set_xlabel("t [s]")
    ax.set_title(
        f"RMSE {100 * m['payload_rmse_m']:.2f} cm, max {100 * m['payload_max_err_m']:.2f} cm"
    )
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[1, 3:])
    if "thrust_cmd" in log:
        for i in range(4):
            ax.plot(t, log["thrust_actual"][:, i], f"C{i}", lw=1.2, label=f"rotor {i}")
            ax.plot(t, log["thrust_cmd"][:, i], f"C{i}", lw=0.6, alpha=0.4)
        p = task.params
        ax.axhline(p.thrust_max, color="k", lw=0.8, ls=":")
        ax.axhline(p.thrust_min, color="k", lw=0.8, ls=":")
    ax.set_ylabel("rotor thrust [N] (thin: command)")
    ax.set_xlabel("t [s]")
    ok = "success" if m["success"] else "FAILED: " + "; ".join(m["failures"])
    ax.set_title(ok, fontsize=9, color="g" if m["success"] else "r")
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    if with_est:
        _plot_estimate(fig, grid, log, m)
    if with_id:
        _plot_identification(fig, grid[rows - 1, :3], grid[rows - 1, 3:], log, m, result)
    try:
        fig.tight_layout()
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), "wb")
    finally:
        plt.close(fig)


def _plot_identification(
    fig: Any, cell_m: Any, cell_l: Any, log: dict[str, np.ndarray], m: dict[str, Any], res: Any
) -> None:
    """Last row of flight.png: the identified payload mass and cable length (+- 2 sigma) against
    the simulated vehicle's and the nominal values."""
    t = log["t"]
    plant = m.get("plant", {})
    nominal = res.task.params
    for cell, key, sig, true_key, scale, unit, label in (
        (cell_m, "m_L_est", "m_L_sigma", "m_L", 1000.0, "g", "payload mass"),
        (cell_l, "l_est", "l_sigma", "cable_length", 100.0, "cm", "cable length"),
    ):
        ax = fig.add_subplot(cell)
        est, s = scale * log[key], scale * log[sig]
        ax.fill_between(t, est - 2 * s, est + 2 * s, color="C2", alpha=0.2, lw=0, label="+-2 sigma")
        ax.plot(t, est, "C2", lw=1.5, label="identified")
        nom = scale * getattr(nominal, "l" if true_key == "cable_length" else true_key)
        ax.axhline(nom, color="k", ls=":", lw=1, label="nominal")
        truth = scale * float(plant.get(true_key, nom / scale))
        ax.axhline(truth, color="C0", ls="--", lw=1.2, label="true")
        conv = m.get("est_mass_converged_s" if true_key == "m_L" else "est_length_converged_s")
        ax.set_title(
            f"{label}: {est[-1]:.1f} {unit} (true {truth:.1f}), converged "
            + ("never" if conv is None else f"at {conv:.2f} s"),
            fontsize=9,
        )
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_xlabel("t [s]")
        lo, hi = min(truth, nom, float(est.min())), max(truth, nom, float(est.max()))
        pad = 0.15 * (hi - lo) + 0.02 * abs(truth)
        ax.set_ylim(lo - pad, hi + pad)
        ax.legend(fontsize=8, ncol=2)
        ax.grid(alpha=0.3)


def _plot_estimate(fig: Any, grid: Any, log: dict[str, np.ndarray], m: dict[str, Any]) -> None:
    """Third row of flight.png: cable angle, relative position error and NEES vs time."""
    t = log["t_est"]
    ok = log["est_initialized"]
    if m.get("est_angle_rmse_deg") is None:
        ax = fig.add_subplot(grid[2, :])
        ax.text(0.5, 0.5, "the estimator never received a detection", ha="center", va="center")
        ax.set_axis_off()
        return
    stale = ok & (np.nan_to_num(log["est_update_age"], nan=np.inf) > 0.1)  # no detection

    def shade(ax: Any) -> None:
        if stale.any():
            ax.fill_between(
                t,
                0,
                1,
                where=stale,
                transform=ax.get_xaxis_transform(),
                color="0.6",
                alpha=0.25,
                lw=0,
                label="no update > 0.1 s",
            )

    ax = fig.add_subplot(grid[2, :2])
    ax.plot(log["t"], np.degrees(log["cable_angle"]), "C0", lw=1.2, label="truth")
    est_ang = np.degrees(np.arccos(np.clip(-log["p_est"][:, 2], -1.0, 1.0)))
    ax.plot(t, np.where(ok, est_ang, np.nan), "C2", lw=1, label="estimate")
    shade(ax)
    ax.set_ylabel("cable angle [deg]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"direction RMSE {m['est_angle_rmse_deg']:.2f} deg", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[2, 2:4])
    rel_err = (log["x_L_est"] - log["x_Q_est"]) - (log["x_L"] - log["x_Q"])
    err = np.where(ok, 100 * np.linalg.norm(rel_err, axis=1), np.nan)
    l = float(np.median(np.linalg.norm(log["x_L"] - log["x_Q"], axis=1)))
    sig = 100 * l * np.sqrt(np.maximum(np.trace(log["est_P"][:, :3, :3], axis1=1, axis2=2), 0.0))
    ax.plot(t, err, "C3", lw=1, label="|error|")
    ax.plot(t, np.where(ok, 2 * sig, np.nan), "k", lw=0.8, alpha=0.6, label="2 sigma")
    shade(ax)
    ax.set_yscale("log")
    ax.set_ylabel("relative position error [cm]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"RMSE {100 * m['est_pos_rmse_m']:.2f} cm (x_L - x_Q)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")

    ax = fig.add_subplot(grid[2, 4:])
    lo, hi = m["est_nees_band95"]
    ax.semilogy(t, np.where(ok, log["est_nees"], np.nan), "C4", lw=0.7, label="NEES")
    ax.axhspan(lo, hi, color="g", alpha=0.12, label=f"95 % chi2({NEES_DOF})")
    ax.axhline(NEES_DOF, color="g", lw=0.8)
    if m["est_nees_mean"] is not None:
        ax.axhline(m["est_nees_mean"], color="C4", lw=1, ls="--", label="mean")
    shade(ax)
    ax.set_xlabel("t [s]")
    ax.set_title(
        f"NEES mean {m['est_nees_mean']:.2f}, {100 * m['est_nees_in_band']:.0f} % in band",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, which="both")


def _draw_box(ax: Any, box: Box) -> None:
    c, h = np.asarray(box.pos), np.asarray(box.half_size)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(np.array(corners[i]) - corners[j]) > 1e-12) == 1:
                ax.plot(*np.array([corners[i], corners[j]]).T, color="0.5", lw=0.6)


# ---------------------------------------------------------------------------- CLI
SUMMARY_KEYS = (
    "success",
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "completion_time_s",
    "crashed",
    "slack_fraction",
    "max_tilt_deg",
    "time_scale_alpha",
)

EST_SUMMARY_KEYS = (
    "est_angle_rmse_deg",
    "est_pos_rmse_m",
    "est_vel_rmse_mps",
    "est_abs_pos_rmse_m",
    "est_nees_mean",
    "est_updates",
    "est_rejected",
    "camera_dropouts_total",
    "latency_compensation",
)
"""Summary rows added for an estimator flight (those present in the metrics)."""


def print_summary(result: FlightResult, paths: dict[str, Path] | None = None) -> None:
    """A short rich table of the headline metrics (and where the files are)."""
    from rich.console import Console
    from rich.table import Table

    m = result.metrics
    tab = Table(
        title=f"{m['task']} / {m['controller']} @ {m['control_freq']:g} Hz, seed {m['seed']}, "
        f"obs {m['state_source']}"
    )
    tab.add_column("metric")
    tab.add_column("value", justify="right")
    keys = SUMMARY_KEYS + tuple(k for k in EST_SUMMARY_KEYS if k in m)
    for k in keys:
        v = m[k]
        tab.add_row(k, "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)))
    if m["failures"]:
        tab.add_row("failures", "; ".join(m["failures"]))
    con = Console()
    con.print(tab)
    if paths:
        for kind, p in paths.items():
            con.print(f"  {kind:10s} {p}")


def _cmd_fly(args: argparse.Namespace) -> int:
    # Every argument is checked before the task is planned and flown.
    if args.state_source not in STATE_SOURCES:
        raise ValueError(
            f"unknown --obs {args.state_source!r}; valid: {', '.join(sorted(STATE_SOURCES))}"
        )
    if args.waypoints is not None and args.task != "waypoints":
        raise ValueError("--waypoints applies to --task waypoints")
    source: str | StateSource = args.state_source
    if args.camera_dropout:
        src = STATE_SOURCES[args.state_source]()
        if not hasattr(src, "dropouts"):
            raise ValueError(
                f"--camera-dropout needs a camera-based --obs, not {args.state_source!r}"
            )
        from slungenv.sensors.measurement import check_windows

        src.dropouts = check_windows(args.camera_dropout, "--camera-dropout")
        source = src
    plant = None if args.plant is None else dict(args.plant)
    if plant is not None:
        DEFAULT_PARAMS.changed(plant, "--plant")  # a bad field or value fails before planning
    name = f"{args.task}_{args.controller}_s{args.seed}"
    if args.state_source != "truth":
        name += f"_{args.state_source}"
    out = check_out_dir(args.out or Path("results") / "fly" / name)
    wp, dur = (None, None) if args.waypoints is None else load_waypoints(args.waypoints)
    task = make_task(args.task, seed=args.seed, waypoints=wp, durations=dur)
    res = fly(
        task,
        args.controller,
        control_freq=args.control_freq,
        seed=args.seed,
        video=args.video,
        state_source=source,
        latency_compensation=not args.no_latency_compensation,
        plant=plant,
    )
    paths = save_results(res, out, video=args.video)
    print_summary(res, paths)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    check_out_dir(args.out)
    try:
        res = fly("swing", "payload", control_freq=100.0, video=not args.no_video)
    except VideoError as exc:
        print(f"slungenv demo: {exc}; writing the results without the video", file=sys.stderr)
        res = fly("swing", "payload", control_freq=100.0)
    video = bool(res.frames)
    paths = save_results(res, args.out, video=video)
    print_summary(res, paths)
    print(f"demo results in {Path(args.out).resolve()}")
    return 0


def _window_arg(text: str) -> tuple[float, float]:
    try:
        t0, t1 = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise argparse.ArgumentTypeError(f"need finite T0 < T1, got {text!r}")
    return t0, t1


def _plant_arg(text: str) -> tuple[str, Any]:
    """``FIELD=VALUE`` of ``--plant`` (the field and the value are checked by
    :meth:`SystemParams.changed <slungenv.params.SystemParams.changed>`)."""
    key, sep, val = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        nums = [float(v) for v in val.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: {val!r} is not a number") from None
    return key, (nums[0] if len(nums) == 1 else tuple(nums))


def add_cli(subparsers: Any) -> None:
    """Register ``fly`` and ``demo`` (picked up by :mod:`slungenv.cli`)."""
    p = subparsers.add_parser("fly", help="fly a task closed loop and write metrics, plots, video")
    p.add_argument("--task", required=True, choices=TASK_NAMES)
    p.add_argument(
        "--waypoints",
        type=Path,
        default=None,
        help='JSON file {"waypoints": [[x,y,z],...], "durations": [...]} (waypoints task)',
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=("payload", "adaptive", "quad"), default="payload")
    p.add_argument(
        "--plant",
        type=_plant_arg,
        nargs="+",
        default=None,
        metavar="FIELD=VALUE",
        help="simulate a vehicle that differs from the nominal model the controller and the "
        "estimator are told, e.g. --plant m_L=0.2 cable_length=0.54 (SystemParams fields; "
        "a vector as comma-separated numbers)",
    )
    p.add_argument("--control-freq", type=float, default=100.0, help="controller rate [Hz]")
    p.add_argument(
        "--obs",
        "--state-source",
        dest="state_source",
        default="truth",
        help="what the controller sees: truth (the simulator's state), ekf (sensors + "
        "geometric fisheye camera + payload EKF), image (rendered camera + tag detector + EKF), "
        "or another registered state source",
    )
    p.add_argument(
        "--no-latency-compensation",
        action="store_true",
        help="apply late camera detections on arrival, as if current (estimator sources)",
    )
    p.add_argument(
        "--camera-dropout",
        type=_window_arg,
        action="append",
        default=[],
        metavar="T0:T1",
        help="force a camera dropout over [T0, T1) seconds (repeatable)",
    )
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--video", action="store_true", help="also write flight.mp4 (track camera)")
    p.set_defaults(func=_cmd_fly)
    d = subparsers.add_parser("demo", help="fly the expert on the swing task and write the results")
    d.add_argument("--out", type=Path, default=Path("results") / "demo")
    d.add_argument("--no-video", action="store_true", help="skip the MP4")
    d.set_defaults(func=_cmd_demo)


__all__ = [
    "EST_SUMMARY_KEYS",
    "SUMMARY_KEYS",
    "add_cli",
    "plot_flight",
    "print_summary",
    "save_results",
    "write_video",
]
