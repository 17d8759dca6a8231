"""The expert on ground truth, compiled chunks against fly's Python loop, on any course.

``python docs/results/bench/expert_rtf.py waypoints 900123`` flies ``make_task(task, seed)``
with the payload cascade on truth (``record=False``), once untimed and 3 times timed, first in
compiled chunks (:mod:`slungenv.world.expert`), then with ``ExpertFlight.of`` patched to None
(the Python loop), and prints each real-time factor (flown time over the median CPU time) and
the payload RMSE (the same in both: the flights are bit for bit equal).
"""

from __future__ import annotations

import sys
import time

import slungenv.world.expert as X
from slungenv.flight import fly
from slungenv.tasks import make_task


def rtf(task) -> tuple[float, float]:  # noqa: ANN001
    fly(task, record=False)
    ts = []
    for _ in range(3):
        t = time.process_time()
        r = fly(task, record=False)
        ts.append(time.process_time() - t)
    flown = r.metrics.get("crash_time_s") or task.duration
    return flown / sorted(ts)[1], r.metrics["payload_rmse_m"]


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not argv[1].isdigit():
        print("usage: expert_rtf.py TASK SEED", file=sys.stderr)
        return 2
    task = make_task(argv[0], seed=int(argv[1]))
    a = rtf(task)
    X.ExpertFlight.of = classmethod(lambda cls, *args: None)  # the Python loop from here on
    b = rtf(task)
    print(
        f"{argv[0]} seed {argv[1]}: compiled {a[0]:.1f} x (rmse {a[1]:.6f} m), "
        f"Python loop {b[0]:.1f} x (rmse {b[1]:.6f} m)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
