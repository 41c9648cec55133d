"""Limits checked before work starts: the memory a request will need, and how many runs a sweep
expands to. A request past a limit is refused with the estimate in the message, instead of
ending in a MemoryError (or in swap) hours later.

The caps: ``TSLAM_MEMORY_CAP_GB`` (default 4 GiB) and ``TSLAM_MAX_RUNS`` (default 100 000)
in the environment. The estimates are of the large arrays a request allocates, from their
sizes and dtypes; they leave out small things (Python objects, libraries), so the real peak is
somewhat higher, never lower by much.
"""

from __future__ import annotations

import math
import os

from tslam.errors import UsageError

GIB = 1024**3
DEFAULT_MEMORY_CAP_GB = 4.0
DEFAULT_MAX_RUNS = 100_000


def _env_number(name: str, default: float) -> float:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"${name}={text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"${name}={text!r} must be a positive number")
    return value


def memory_cap_bytes() -> float:
    """The memory a single request may plan to use, bytes (``$TSLAM_MEMORY_CAP_GB``)."""
    return _env_number("TSLAM_MEMORY_CAP_GB", DEFAULT_MEMORY_CAP_GB) * GIB


def max_runs() -> int:
    """The most runs a sweep may expand to (``$TSLAM_MAX_RUNS``)."""
    return int(_env_number("TSLAM_MAX_RUNS", DEFAULT_MAX_RUNS))


def check_memory(estimate_bytes: float, what: str, parts: dict | None = None) -> None:
    """Refuse (:class:`UsageError`) a request whose estimate is past the cap; ``parts`` (name ->
    bytes) say where the estimate comes from."""
    cap = memory_cap_bytes()
    if estimate_bytes <= cap:
        return
    detail = ""
    if parts:
        biggest = sorted(parts.items(), key=lambda kv: -kv[1])[:3]
        detail = " (" + ", ".join(f"{k} {v / GIB:.3g} GiB" for k, v in biggest) + ")"
    raise UsageError(
        f"{what} would need about {estimate_bytes / GIB:.3g} GiB{detail}, more than the cap of "
        f"{cap / GIB:.3g} GiB: ask for less, or raise TSLAM_MEMORY_CAP_GB"
    )


def check_runs(n_runs: int, what: str) -> None:
    cap = max_runs()
    if n_runs > cap:
        raise UsageError(
            f"{what} expands to {n_runs:,} runs, more than the cap of {cap:,}: "
            "split it, or raise TSLAM_MAX_RUNS"
        )


def square_cells(extent_m: float, resolution_m: float) -> float:
    """Cells of a square grid ``extent_m`` a side with ``resolution_m`` cells."""
    return (extent_m / resolution_m) ** 2


def particle_filter_bytes(settings: dict, n_steps: int | None) -> dict:
    """The large arrays of a ``pf`` run (:mod:`tslam.backends.particle_filter`), by part:

    - ``final map``: the best particle's map read out dense (int16) and as probabilities
      (float64) after the run, ``cells x 10`` bytes;
    - ``tile tables``: each particle's row of tile indexes (int32), twice over resampling;
    - ``true map`` (localisation): the rasterised distance (float64), feathered map and its
      units, ``cells x 26``; and the clearance model's distance map at its own resolution;
    - ``path history`` (``smoothed_output``): every step's particle poses (float32) and parents
      (int32), ``n_steps x n_particles x 16``;
    - ``per-step work``: per-particle transforms of a whisk's points, ``n_particles x 4 KiB``.
    """
    n_particles = int(settings.get("n_particles", 100))
    extent = float(settings.get("extent_m", 4.0))
    resolution = float(settings.get("resolution_m", 0.0125))
    tile = int(settings.get("tile_cells", 64))
    cells = square_cells(extent, resolution)
    side = math.sqrt(cells) / tile
    n_tiles = math.ceil(side) ** 2 if math.isfinite(side) else math.inf
    parts = {
        "final map": cells * 10.0,
        "tile tables": n_particles * n_tiles * 4.0 * 2,
        "per-step work": n_particles * 4096.0,
    }
    if settings.get("mode") == "localisation":
        parts["true map"] = cells * 26.0
        if settings.get("localisation_model") == "clearance":
            fine = float(settings.get("clearance_resolution_m", 0.005))
            parts["clearance map"] = square_cells(extent, fine) * 26.0
    if settings.get("smoothed_output", True) and n_steps:
        parts["path history"] = float(n_steps) * n_particles * 16.0
    return parts


def pose_graph_bytes(settings: dict) -> dict:
    """The large arrays of a ``graph`` run that scale with a setting: its final map."""
    extent = settings.get("map_extent_m", 4.0)
    resolution = float(settings.get("map_resolution_m", 0.0125))
    field = float(settings.get("field_resolution_m", 0.01))
    parts = {"likelihood field": square_cells(4.0, field) * 8.0}
    if extent is not None:
        parts["final map"] = square_cells(float(extent), resolution) * 16.0
    return parts


def run_bytes(method: str, settings: dict, n_steps: int | None) -> dict:
    """The parts of the memory a run of ``method`` with (validated) ``settings`` will need."""
    if method == "pf":
        return particle_filter_bytes(settings, n_steps)
    if method == "graph":
        return pose_graph_bytes(settings)
    return {}


def check_run(method: str, settings: dict, n_steps: int | None, what: str) -> None:
    parts = run_bytes(method, settings, n_steps)
    check_memory(sum(parts.values()), what, parts)


def whisker_log_bytes(n_whisks: int, n_whiskers: int, n_sweep_points: int = 10) -> float:
    """A whisker log of ``n_whisks`` (:mod:`tslam.logs.whisker`'s arrays, float64): the tips
    ``W x S x 2``, two contact points ``W x 2`` each, deflection, contact flags, poses."""
    per_whisk = n_whiskers * (n_sweep_points * 2 + 2 + 2 + 1) * 8 + n_whiskers + 7 * 8
    return float(n_whisks) * per_whisk


def check_simulation(n_whisks: int, n_whiskers: int) -> None:
    """The simulator holds a log in memory and writes it: twice the log."""
    log_bytes = whisker_log_bytes(n_whisks, n_whiskers)
    check_memory(
        2 * log_bytes, f"simulating {n_whisks:,} whisks", {"the log, and its copy": 2 * log_bytes}
    )
