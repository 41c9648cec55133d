"""A run you can watch without a viewer: ``tslam animate RUN_DIR --out run.gif``.

Each frame is one step (a whisk or a scan) of a saved run: the true, estimated and input
trajectories so far (black, red, dashed blue) with the current poses as arrows, the contacts
sensed at that step (red dots) and the free points swept (light blue), and every contact so far
placed at the estimate's pose of its step (grey): the map as the method's estimate would draw
it, growing. The run's final map, where it has one, is the faint background. The contacts come
from the run's log, read again through :func:`tslam.sources.open_source`; a log that is no
longer at hand leaves them out.

:func:`frames` chooses the steps; :func:`animate` draws and writes them (GIF with Pillow, which
matplotlib brings; MP4 where matplotlib finds ffmpeg).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from tslam.errors import TslamError, UsageError

log = logging.getLogger(__name__)

ARROW_M = 0.08  # the pose arrows' length at a 3 m view; scaled with the view


def frames(n_steps: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` step indices from 0 to ``n_steps - 1``, evenly spread, both ends
    included."""
    if n_steps < 1:
        raise TslamError("the run has no steps to animate")
    if n_steps <= max_frames:
        return np.arange(n_steps)
    if max_frames <= 1:
        return np.array([n_steps - 1])
    return np.unique(np.linspace(0, n_steps - 1, max_frames).round().astype(int))


def step_points(result, n_steps: int) -> tuple[list, list] | None:
    """``(contacts, free)``: per step the sensed points in the world, placed at the run's
    online estimate of that step; None when the log cannot be read again."""
    from tslam import geometry, sources

    try:
        src = sources.open_source(result.log, result.noise_level, max_steps=n_steps)
    except Exception as exc:  # the animation is still useful without the contacts
        log.warning("contacts left out: cannot read the log %s again (%s)", result.log, exc)
        return None
    contacts, free = [], []
    for step in src.steps():
        pose = result.poses[step.index]
        contacts.append(geometry.transform_points(pose, np.asarray(step.contacts, float)))
        free.append(geometry.transform_points(pose, np.asarray(step.free, float)))
    return contacts, free


def _bounds(result, contacts) -> tuple[float, float, float, float]:
    from tslam.report.figures import _poses_bounds, observed_bounds

    boxes = [_poses_bounds(result.ground_truth, result.poses)]
    if result.map is not None:
        boxes.append(observed_bounds(result.map))
    if contacts:
        every = np.vstack([c for c in contacts if len(c)] or [np.empty((0, 2))])
        if len(every):
            lo, hi = np.percentile(every, [1, 99], axis=0)
            boxes.append((lo[0], hi[0], lo[1], hi[1]))
    boxes = [b for b in boxes if b is not None]
    x0, y0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
    x1, y1 = max(b[1] for b in boxes), max(b[3] for b in boxes)
    pad = 0.05 * max(x1 - x0, y1 - y0, 0.1)
    return x0 - pad, x1 + pad, y0 - pad, y1 + pad


def animate(
    folder: str | Path,
    out: str | Path,
    max_frames: int = 200,
    fps: int = 15,
    with_contacts: bool = True,
) -> Path:
    """Write an animation of the run in ``folder`` to ``out`` (``.gif`` or ``.mp4``)."""
    import matplotlib.animation as animation
    from matplotlib.figure import Figure

    from tslam.report.figures import INPUT_LABEL, add_colour_bar, plot_map
    from tslam.run import RunResult

    out = Path(out)
    if out.suffix not in (".gif", ".mp4"):
        raise UsageError(f"--out {out}: the animation is a .gif or an .mp4")
    if out.suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise UsageError("an .mp4 needs ffmpeg on the PATH; write a .gif instead")
    result = RunResult.load(folder)
    n = len(result.poses)
    picks = frames(n, max_frames)
    points = step_points(result, n) if with_contacts else None
    contacts, free = points if points is not None else ([], [])

    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot()
    if result.map is not None:
        image = plot_map(ax, result.map)
        image.set_alpha(0.35)
        add_colour_bar(fig, image, ax)
    x0, x1, y0, y1 = _bounds(result, contacts)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    arrow = ARROW_M * max(x1 - x0, y1 - y0) / 3.0

    (seen,) = ax.plot(
        [], [], ".", color="0.45", markersize=1.5, label="contacts so far (at the estimate)"
    )
    (swept,) = ax.plot(
        [], [], ".", color="lightskyblue", markersize=2, label="swept free, this step"
    )
    (touch,) = ax.plot([], [], "o", color="tab:red", markersize=3.5, label="contacts, this step")
    trails = {}
    series = [
        ("truth", result.ground_truth, "black", "-", "ground truth", 2),
        ("estimate", result.poses, "tab:red", "-", f"{result.method} (online)", 3),
        ("input", result.odometry, "tab:blue", "--", INPUT_LABEL, 4),
    ]
    for key, poses, color, style, label, order in series:
        if poses is not None:
            (line,) = ax.plot([], [], style, color=color, linewidth=1.0, label=label, zorder=order)
            heading = ax.quiver(
                [poses[0, 0]], [poses[0, 1]], [1.0], [0.0], color=color, angles="xy",
                scale_units="xy", scale=1.0, width=0.006, zorder=order + 1,
            )  # fmt: skip
            trails[key] = (poses, line, heading)
    ax.legend(fontsize=7, loc="upper right", framealpha=0.8)
    title = ax.set_title("", fontsize=9)

    def draw(frame: int):
        k = int(picks[frame])
        for poses, line, heading in trails.values():
            line.set_data(poses[: k + 1, 0], poses[: k + 1, 1])
            heading.set_offsets([poses[k, :2]])
            heading.set_UVC([arrow * np.cos(poses[k, 2])], [arrow * np.sin(poses[k, 2])])
        if contacts:
            so_far = [c for c in contacts[: k + 1] if len(c)]
            if so_far:
                seen.set_data(*np.vstack(so_far).T)
            touch.set_data(*(contacts[k].T if len(contacts[k]) else ([], [])))
            swept.set_data(*(free[k].T if len(free[k]) else ([], [])))
        text = f"{result.method} on {Path(result.log).name}: step {k + 1} of {n}, t = {result.t[k]:.1f} s"
        if result.ground_truth is not None:
            error = np.hypot(*(result.poses[k, :2] - result.ground_truth[k, :2]))
            text += f", error {error:.3f} m"
        title.set_text(text)
        return []

    movie = animation.FuncAnimation(fig, draw, frames=len(picks), blit=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = (
        animation.PillowWriter(fps=fps) if out.suffix == ".gif" else animation.FFMpegWriter(fps=fps)
    )
    movie.save(out, writer=writer, dpi=80)
    return out
