"""tslam animate: the frames chosen, the contacts placed at their step's pose, a GIF written."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tslam.cli import main
from tslam.errors import UsageError
from tslam.logs import whisker
from tslam.report import animation
from tslam.robot.simulator import simulate_to_file
from tslam.run import RunResult, run


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("anim")
    log = simulate_to_file(n_whisks=30, seed=6, out=root / "log.npz")
    return run(log, "dead-reckoning").save(root / "run"), log


def test_frames_spread_evenly_with_both_ends():
    assert list(animation.frames(5, 10)) == [0, 1, 2, 3, 4]
    assert list(animation.frames(11, 3)) == [0, 5, 10]
    assert list(animation.frames(100, 1)) == [99]
    with pytest.raises(Exception, match="no steps"):
        animation.frames(0, 10)


def test_contacts_are_each_steps_own_placed_at_its_pose(run_folder):
    folder, log_path = run_folder
    result = RunResult.load(folder)
    result.poses = np.zeros_like(result.poses)  # the identity: world points = head-frame points
    contacts, free = animation.step_points(result, len(result.poses))
    log = whisker.load(log_path)
    assert len(contacts) == len(log.t) == len(free)
    touched = [k for k in range(len(log.t)) if log.contact[k].any()]
    assert touched, "the short log touches something"
    for k in touched:
        np.testing.assert_allclose(contacts[k], log.contact_est[k][log.contact[k]])
    shifted = RunResult.load(folder)
    shifted.poses = np.tile([1.0, 2.0, 0.0], (len(shifted.poses), 1))
    moved, _ = animation.step_points(shifted, len(shifted.poses))
    np.testing.assert_allclose(moved[touched[0]], contacts[touched[0]] + [1.0, 2.0])


def test_animate_writes_a_gif_with_a_frame_per_chosen_step(run_folder, tmp_path, capsys):
    folder, _ = run_folder
    out = tmp_path / "run.gif"
    assert main(["animate", str(folder), "--out", str(out), "--frames", "12", "--fps", "5"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with Image.open(out) as gif:
        assert gif.n_frames == 12


def test_animate_refuses_what_it_cannot_write(run_folder, tmp_path):
    folder, _ = run_folder
    with pytest.raises(UsageError, match="a .gif or an .mp4"):
        animation.animate(folder, tmp_path / "run.avi")
    import matplotlib.animation as mpl_animation

    if not mpl_animation.writers.is_available("ffmpeg"):
        with pytest.raises(UsageError, match="needs ffmpeg"):
            animation.animate(folder, tmp_path / "run.mp4")
