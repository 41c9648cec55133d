"""Compile the numba kernels once, at set-up, so that no run pays for it.

numba compiles a kernel on its first call and keeps the machine code in ``__pycache__``
(``cache=True``); a fresh clone would otherwise spend about 15 s of CPU of its first laser run
(and as much of its first whisker run) compiling. :func:`warm_up` runs each back-end briefly on
the packaged logs, along the paths that reach every kernel: the particle filter, both touch
front-ends of the graph, and the laser graph with its loop search forced on a short stretch of
the Intel log. ``bash run.sh setup`` calls it when the package's sources change.
"""

from __future__ import annotations

import logging

# (log, method, settings, steps): short, but each reaches the kernels of its path.
RUNS = (
    ("shrewbot-arena", "pf", {}, 60),
    ("shrewbot-arena", "pf", {"mode": "localisation", "localisation_model": "clearance"}, 30),
    ("shrewbot-arena", "graph", {"front_end": "submaps", "loop_min_gap": 1}, 200),
    ("shrewbot-arena", "graph", {"front_end": "map", "loop_min_gap": 1}, 200),
    ("intel", "pf", {"n_particles": 2}, 30),
    # Loops tried from the third keyframe on, between any two keyframes near enough.
    ("intel", "graph", {"loop_min_gap": 40, "near_m": 5.0}, 200),
)


def warm_up() -> list[str]:
    """Run every entry of :data:`RUNS`; returns one line per run (what ran, its CPU seconds)."""
    import time

    from tslam import run

    lines = []
    for name, method, settings, steps in RUNS:
        start = time.process_time()
        run.run(name, method, dict(settings), max_steps=steps)
        lines.append(
            f"{method} on {steps} steps of {name}: {time.process_time() - start:.1f} CPU s"
        )
    return lines


def main() -> None:
    import warnings

    logging.disable(logging.WARNING)  # short runs warn of undefined metrics: not the point here
    warnings.simplefilter("ignore")
    for line in warm_up():
        print(line)


if __name__ == "__main__":
    main()
