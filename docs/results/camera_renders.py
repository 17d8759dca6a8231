"""The tag detector on MuJoCo renders, by anti-aliasing samples: ``python docs/results/camera_renders.py``.

Renders the downward camera (752 x 480, fovy 140 deg) at seeded poses like
``tests/test_tag_size.py``'s (hover range ~0.53 m, cable up to 40 deg, vehicle tilts up to
0.3 rad), runs the detector and prints, per sample count: the outer semi-major axis error
against the true rim ellipse (mean, std), the centre's pixel error against the projected tag
centre (mean, RMS, max), the range from the apparent size with no bias calibration (mean, std)
and the orientation error where the ellipse has one (a - b > 1 and > 1.5 px), and the time per
render. The figures of :data:`slungenv.estimation.loop.IMAGE_RENDER_SAMPLES` and
:data:`slungenv.sensors.camera.PINHOLE_SIZE_SIGMA` / ``PINHOLE_SIZE_BIAS`` come from
``--frames 300 --seed 123``. Needs ``MUJOCO_GL=egl`` (set here if unset).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from slungenv.geometry import rot_x, rot_y, rot_z  # noqa: E402
from slungenv.model import TAG_OUTER_GEOM  # noqa: E402
from slungenv.params import DEFAULT_PARAMS as P  # noqa: E402
from slungenv.sensors import tag_range  # noqa: E402
from slungenv.sensors.camera import CameraCalibration, camera_extrinsics, world_to_camera  # noqa: E402
from slungenv.sensors.measurement import CameraSensor  # noqa: E402
from slungenv.sim import Simulator  # noqa: E402
from slungenv.state import SlungState  # noqa: E402

W, H, FOVY = 752, 480, 140.0


def measure(samples: int, frames: int, seed: int) -> dict[str, float]:
    sim = Simulator(P, camera_fovy=FOVY)
    cal = CameraCalibration.pinhole(W, H, FOVY, size_bias=0.0)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(0))
    g = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, TAG_OUTER_GEOM)
    rng = np.random.default_rng(seed)
    da, dc, rel, gap, ab, ms = [], [], [], [], [], []
    for _ in range(frames):
        ang, az = rng.uniform(0, math.radians(40)), rng.uniform(0, 2 * np.pi)
        p = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
        R = (
            rot_z(rng.uniform(-3, 3))
            @ rot_x(rng.uniform(-0.3, 0.3))
            @ rot_y(rng.uniform(-0.3, 0.3))
        )
        sim.reset(SlungState.from_payload(P, x_L=[0.3, -0.2, 1.0], p=p, R=R))
        s = sim.state
        normal = sim.data.geom_xmat[g].reshape(3, 3)[:, 2]
        top = sim.data.geom_xpos[g] + normal * sim.model.geom_size[g][1]
        X_C = world_to_camera(P, s.x_Q, s.R, top)
        _, R_BC = camera_extrinsics(P)
        true = cal.circle_ellipse(X_C, R_BC.T @ (s.R.T @ normal), P.tag_radius)
        pix, _ = cal.project(X_C)
        t0 = time.perf_counter()
        img = sim.render("downward", W, H, shadows=False, samples=samples)
        ms.append((time.perf_counter() - t0) * 1e3)
        m = cam.capture_image(0.0, img)
        cam.arrived(1.0)
        if m is None or m.axes is None or true is None:
            continue
        da.append(m.axes[0] - true[0])
        dc.append(float(np.linalg.norm(m.pixel - pix)))
        rel.append(tag_range(cal, m, P.tag_radius)[0] / float(np.linalg.norm(X_C)) - 1)
        d = abs(m.axis_angle - true[2]) % math.pi
        gap.append(min(d, math.pi - d))
        ab.append(true[0] - true[1])
    sim.close()
    da, dc, rel, gap, ab = map(np.array, (da, dc, rel, gap, ab))
    return {
        "frames": len(da),
        "axis_err_mean_px": da.mean(),
        "axis_err_std_px": da.std(),
        "centre_err_mean_px": dc.mean(),
        "centre_err_rms_px": math.sqrt(np.mean(dc**2)),
        "centre_err_max_px": dc.max(),
        "range_err_mean_pct": 100 * rel.mean(),
        "range_err_std_pct": 100 * rel.std(),
        "orientation_max_rad_ab_gt_1": gap[ab > 1.0].max(),
        "orientation_rms_rad_ab_gt_1": math.sqrt(np.mean(gap[ab > 1.0] ** 2)),
        "orientation_max_rad_ab_gt_1.5": gap[ab > 1.5].max(),
        "render_ms_median": float(np.median(ms[1:])),  # the first creates the renderer
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--samples", type=int, nargs="+", default=[0, 4])
    a = ap.parse_args(argv)
    if a.frames < 2 or any(n < 0 for n in a.samples):
        ap.error(f"--frames must be >= 2 and --samples >= 0, got {a.frames}, {a.samples}")
    for n in a.samples:
        r = measure(n, a.frames, a.seed)
        print(f"samples {n}: " + ", ".join(f"{k} {v:.3g}" for k, v in r.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
