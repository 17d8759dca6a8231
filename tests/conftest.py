import os

# Offscreen rendering without a display; tests that render rely on this.
os.environ.setdefault("MUJOCO_GL", "egl")
