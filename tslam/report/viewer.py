"""A run you can watch in the rerun viewer: ``tslam view RUN_DIR`` writes a recording (``.rrd``).

rerun-sdk is an optional extra (``pip install 'tslam[view]'``); this is the only module that
imports it, inside its functions. The recording has two timelines, ``step`` and ``time`` (the
log's seconds), and under ``world/`` (metres, z = 0):

- ``map``: the run's final map, where it has one (a grid map with its cell size and origin);
- ``truth``, ``estimate``, ``input``: at each step the pose (an arrow) and the path so far (a
  line strip, refreshed every ``path_every`` steps and at the last);
- ``contacts/now`` and ``free/now``: what the sensor reported at that step, placed at the
  estimate's pose; ``contacts/all``: every contact so far (refreshed like the paths), the map as
  the estimate would draw it;
- ``errors/position``: the estimate's unaligned position error, where there is ground truth;
- ``graph/keyframes`` and ``graph/loops/added``, ``graph/loops/rejected`` (a ``graph`` run):
  the keyframes so far and every loop matched so far (from the run's diagnostics, as each was
  found), drawn between the final estimate's poses of its two ends.

A run folder does not hold the particle filter's cloud, so the recording does not either.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tslam.errors import UsageError

COLOURS = {"truth": (0, 0, 0), "estimate": (214, 39, 40), "input": (31, 119, 180)}


def _rerun():
    try:
        import rerun
    except ImportError:
        raise UsageError(
            "tslam view needs rerun-sdk: pip install 'tslam[view]' (or tslam animate for a GIF)"
        ) from None
    return rerun


def _xyz(xy) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(len(xy))])


def _graph_structure(result):
    """``(keyframe steps or None, loops)`` of a ``graph`` run, from its settings and diagnostics."""
    loops = list((result.diagnostics or {}).get("loops", []))
    interval = (result.settings or {}).get("keyframe_interval")
    if "n_keyframes" not in (result.diagnostics or {}) or not interval:
        return None, loops
    return np.arange(0, len(result.poses), int(interval)), loops


def record(
    folder: str | Path,
    out: str | Path | None = None,
    path_every: int = 10,
    with_contacts: bool = True,
) -> Path:
    """Write the recording of the run in ``folder`` to ``out`` (default ``FOLDER/run.rrd``)."""
    from tslam.report.animation import step_points
    from tslam.run import RunResult

    rr = _rerun()
    result = RunResult.load(folder)
    out = Path(folder) / "run.rrd" if out is None else Path(out)
    if out.suffix != ".rrd":
        raise UsageError(f"--out {out}: a rerun recording is an .rrd file")
    n = len(result.poses)
    points = step_points(result, n) if with_contacts else None
    rec = rr.RecordingStream("tslam", recording_id=f"{result.method}-{result.log}-{result.seed}")
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(out)
    if result.map is not None:
        grid = result.map
        rows, cols = grid.probability.shape
        rec.log(
            "world/map",
            rr.GridMap(
                data=(np.clip(grid.probability, 0, 1) * 100).astype(np.uint8).tobytes(),
                format=rr.components.ImageFormat(
                    width=cols, height=rows, color_model="L", channel_datatype="U8"
                ),
                cell_size=float(grid.resolution),
                translation=[float(grid.origin[0]), float(grid.origin[1]), -0.01],
                colormap=rr.components.Colormap.RvizMap,
            ),
            static=True,
        )
    keyframes, loops = _graph_structure(result)
    series = {"truth": result.ground_truth, "estimate": result.poses, "input": result.odometry}
    series = {k: np.asarray(v, float) for k, v in series.items() if v is not None}
    arrow = 0.05 * max(np.ptp(result.poses[:, 0]), np.ptp(result.poses[:, 1]), 1.0)
    for k in range(n):
        rec.set_time("step", sequence=k)
        rec.set_time("time", duration=float(result.t[k]))
        refresh = k % max(path_every, 1) == 0 or k == n - 1
        for name, poses in series.items():
            pose = poses[k]
            heading = [arrow * np.cos(pose[2]), arrow * np.sin(pose[2]), 0.0]
            colour = COLOURS[name]
            rec.log(
                f"world/{name}/pose",
                rr.Arrows3D(origins=_xyz(pose[:2]), vectors=[heading], colors=[colour]),
            )
            if refresh:
                rec.log(
                    f"world/{name}/path",
                    rr.LineStrips3D([_xyz(poses[: k + 1, :2])], colors=[colour], radii=0.004),
                )
        if points is not None:
            contacts, free = points
            rec.log(
                "world/contacts/now",
                rr.Points3D(_xyz(contacts[k]), colors=[(214, 39, 40)], radii=0.01),
            )
            rec.log(
                "world/free/now", rr.Points3D(_xyz(free[k]), colors=[(135, 206, 250)], radii=0.004)
            )
            if refresh:
                seen = [c for c in contacts[: k + 1] if len(c)]
                if seen:
                    rec.log(
                        "world/contacts/all",
                        rr.Points3D(_xyz(np.vstack(seen)), colors=[(110, 110, 110)], radii=0.003),
                    )
        if keyframes is not None and refresh:
            rec.log(
                "world/graph/keyframes",
                rr.Points3D(_xyz(result.poses[keyframes[keyframes <= k], :2]), radii=0.008),
            )
        if loops and any(lp["k"] == k for lp in loops):
            for status, colour in (("added", (214, 39, 40)), ("rejected", (150, 150, 150))):
                ends = [
                    _xyz(result.poses[[lp["j"], lp["k"]], :2])
                    for lp in loops
                    if lp["k"] <= k and (lp["status"] == "added") == (status == "added")
                ]
                if ends:
                    rec.log(f"world/graph/loops/{status}", rr.LineStrips3D(ends, colors=[colour]))
        if "truth" in series:
            error = float(np.hypot(*(result.poses[k, :2] - series["truth"][k, :2])))
            rec.log("errors/position", rr.Scalars([error]))
    rec.flush()
    rec.disconnect()
    return out
