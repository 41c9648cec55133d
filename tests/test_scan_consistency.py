"""The free-space contradiction of scans at poses, on scans ray-cast in a known room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tslam import geometry
from tslam.errors import TslamError
from tslam.robot.arena import Arena
from tslam.scan_consistency import free_space_contradiction

ROOM = Arena.from_dict(
    {
        "name": "room",
        "wall": {"type": "polygon", "vertices": [[0, 0], [8, 0], [8, 6], [0, 6]]},
        "obstacles": [{"type": "box", "center": [4.0, 3.0], "size": [1.0, 1.0], "angle_deg": 0}],
    }
)


def scan(pose, n_beams=361, max_range=10.0):
    """Beam ends in the laser frame and which beams returned, ray-cast in :data:`ROOM`."""
    angles = np.linspace(-math.pi, math.pi, n_beams, endpoint=False)
    a = pose[2] + angles
    p1 = pose[:2] + max_range * np.stack([np.cos(a), np.sin(a)], -1)
    hit = ROOM.first_hit(np.broadcast_to(pose[:2], p1.shape), p1)
    r = np.where(hit < 1.0, hit * max_range, max_range)
    return np.stack([r * np.cos(angles), r * np.sin(angles)], -1), hit < 1.0


@pytest.fixture(scope="module")
def scans():
    poses = np.array([[1.5, 1.5, 0.0], [6.5, 1.5, 1.0], [6.5, 4.5, 2.0], [1.5, 4.5, -2.5]])
    ends, ok = zip(*(scan(p) for p in poses), strict=True)
    return np.array(ends), np.array(ok), poses


def test_one_scan_hardly_contradicts_itself(scans):
    """Only where a beam grazes a corner does it pass a cell another beam ended in (1 or 2
    of 361 beams here)."""
    ends, ok, poses = scans
    for i in range(len(poses)):
        one = free_space_contradiction(ends[i : i + 1], ok[i : i + 1], poses[i : i + 1], 0.1, 1, 1)
        assert one < 0.01


def test_scans_at_their_true_poses_barely_contradict(scans):
    ends, ok, poses = scans
    c = free_space_contradiction(ends, ok, poses, scan_stride=1, beam_stride=1)
    assert c < 0.02


def test_a_scan_placed_wrong_draws_walls_where_the_others_saw_free_space(scans):
    ends, ok, poses = scans
    wrong = poses.copy()
    wrong[1] = geometry.compose(wrong[1], np.array([0.6, 0.4, 0.15]))
    good = free_space_contradiction(ends, ok, poses, scan_stride=1, beam_stride=1)
    bad = free_space_contradiction(ends, ok, wrong, scan_stride=1, beam_stride=1)
    assert bad > good + 0.1
    # the figure grows with the error
    worse = poses.copy()
    worse[1] = geometry.compose(worse[1], np.array([1.2, 0.8, 0.3]))
    assert free_space_contradiction(ends, ok, worse, scan_stride=1, beam_stride=1) > bad


def test_hand_counted_cells():
    """Two beams along +x from the origin on 1 m cells (the grid starts max_range short of
    the nearest end, 3.7 m): one ends at 5.7 m (passes at 1, 2, 3, 4 and 5 m with stop 0.5),
    the other at 3.7 m (passes at 1, 2 and 3 m). The cell [3.7, 4.7) holds the second beam's
    end and the first one's pass at 4 m; the first beam's end is alone in [5.7, 6.7). So
    C = min(1, 1) / 2 hits = 0.5."""
    ends = np.array([[[5.7, 0.0]], [[3.7, 0.0]]])
    ok = np.ones((2, 1), bool)
    poses = np.zeros((2, 3))
    c = free_space_contradiction(ends, ok, poses, cell=1.0, scan_stride=1, beam_stride=1, stop=0.5)
    assert c == pytest.approx(0.5)


def test_bad_shapes_and_no_returns():
    with pytest.raises(TslamError):
        free_space_contradiction(np.zeros((2, 3, 2)), np.ones((2, 4), bool), np.zeros((2, 3)))
    assert math.isnan(
        free_space_contradiction(np.ones((1, 2, 2)), np.zeros((1, 2), bool), np.zeros((1, 3)))
    )
