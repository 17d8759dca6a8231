import os
import sys

# Headless Linux (no display): render offscreen with EGL. MuJoCo picks its GL backend when it is
# first imported, so this must run before any slungenv import.
if (
    sys.platform.startswith("linux")
    and "MUJOCO_GL" not in os.environ
    and not os.environ.get("DISPLAY")
):
    os.environ["MUJOCO_GL"] = "egl"

from slungenv.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
