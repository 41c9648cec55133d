"""APE and RPE in SE(2): known answers, no reflection, and agreement with evo to 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tslam import evo_adapter, pose_errors
from tslam.errors import TslamError

EVO_NAMES = ("rmse", "mean", "median", "std", "min", "max")


def random_walk(n: int, seed: int, stops: bool = True) -> np.ndarray:
    """A planar path of ``n`` poses, with stretches where the robot stands still (equal path
    lengths, the ties of the pair search)."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0.0, 0.08, n)
    if stops:
        speed[rng.random(n) < 0.15] = 0.0
    heading = np.cumsum(rng.normal(0.0, 0.15, n))
    xy = np.cumsum(np.stack([speed * np.cos(heading), speed * np.sin(heading)], 1), axis=0)
    return np.column_stack([xy, pose_errors.wrap(heading)])


def noisy(ref: np.ndarray, seed: int, theta=0.4, shift=(2.0, -1.0)) -> np.ndarray:
    """The reference with drift and noise, seen in another frame."""
    rng = np.random.default_rng(seed)
    drift = np.cumsum(rng.normal(0, 0.004, (len(ref), 3)), axis=0)
    est = ref + drift
    c, s = math.cos(theta), math.sin(theta)
    out = est.copy()
    out[:, 0] = c * est[:, 0] - s * est[:, 1] + shift[0]
    out[:, 1] = s * est[:, 0] + c * est[:, 1] + shift[1]
    out[:, 2] = pose_errors.wrap(est[:, 2] + theta)
    return out


def test_sim2_alignment_recovers_a_similarity_and_se2_cannot():
    ref = random_walk(300, 1, stops=False)
    theta, scale, shift = 0.7, 0.5, np.array([3.0, 1.0])
    c, s = math.cos(theta), math.sin(theta)
    est = np.column_stack(
        [
            scale * (c * ref[:, 0] - s * ref[:, 1]) + shift[0],
            scale * (s * ref[:, 0] + c * ref[:, 1]) + shift[1],
            pose_errors.wrap(ref[:, 2] + theta),
        ]
    )
    got_theta, _, got_scale = pose_errors.alignment(ref[:, :2], est[:, :2], with_scale=True)
    assert got_theta == pytest.approx(-theta, abs=1e-12)
    assert got_scale == pytest.approx(1 / scale, rel=1e-12)
    assert pose_errors.ape(ref, est, "sim2").max() < 1e-12
    assert pose_errors.ape(ref, est, "sim2", relation="rotation").max() < 1e-12
    assert pose_errors.ape(ref, est, "se2").max() > 0.1


def test_a_mirror_image_is_never_aligned_away():
    t = np.linspace(0, 1, 200)
    ref = np.column_stack([3 * t, np.where(t < 0.5, 0.0, 2 * (t - 0.5)), np.zeros_like(t)])
    mirrored = ref * [1, -1, -1]  # a reflection in the x axis: no rotation makes it the ref
    errors = pose_errors.ape(ref, mirrored, "se2")
    assert errors.max() > 0.2
    r, _ = evo_adapter.evo_alignment(t, ref, t, mirrored)
    assert r[2, 2] == pytest.approx(-1.0)  # evo turns the plane over instead
    assert evo_adapter.ape(t, ref, t, mirrored)["max"] < 1e-9


@pytest.mark.parametrize("seed", [3, 4])
def test_ape_agrees_with_evo_where_evo_rotates_about_z(seed):
    ref = random_walk(1500, seed)
    est = noisy(ref, seed + 10)
    t = np.arange(len(ref), dtype=float)
    r, _ = evo_adapter.evo_alignment(t, ref, t, est)
    assert r[2, 2] == pytest.approx(1.0)
    ours = pose_errors.statistics(pose_errors.ape(ref, est, "se2"))
    theirs = evo_adapter.ape(t, ref, t, est, align=True)
    for name in EVO_NAMES:
        assert ours[name] == pytest.approx(theirs[name], abs=1e-9), name
    raw = pose_errors.statistics(pose_errors.ape(ref, est, "none"))
    assert raw["rmse"] == pytest.approx(
        evo_adapter.ape(t, ref, t, est, align=False)["rmse"], abs=1e-9
    )


@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs", "relation"),
    [
        (1, "frames", False, "translation"),
        (10, "frames", True, "translation"),
        (7, "frames", False, "rotation"),
        (1.0, "m", True, "translation"),
        (1.0, "m", True, "rotation"),
        (0.5, "m", False, "translation"),
        (2.0, "m", False, "rotation"),
    ],
)
def test_rpe_agrees_with_evo(delta, unit, all_pairs, relation):
    ref = random_walk(2000, 7)
    est = noisy(ref, 8)
    t = np.arange(len(ref), dtype=float)
    errors, _ = pose_errors.rpe(ref, est, delta, unit, all_pairs, relation)
    ours = pose_errors.statistics(errors)
    theirs = evo_adapter.rpe(
        t, ref, t, est, delta=delta, delta_unit="m" if unit == "m" else unit,
        pose_relation=relation, all_pairs=all_pairs,
    )  # fmt: skip
    for name in EVO_NAMES:
        assert ours[name] == pytest.approx(theirs[name], abs=1e-9), name


def test_pairs_by_distance_are_evos_pairs_standing_stills_included():
    from evo.core import filters, lie_algebra

    est = random_walk(1200, 9)
    se3 = [lie_algebra.se3(lie_algebra.so3_exp([0, 0, p[2]]), [p[0], p[1], 0.0]) for p in est]
    for all_pairs in (True, False):
        ours = pose_errors.pairs_by_distance(est, 1.0, 0.1, all_pairs)
        theirs = filters.filter_pairs_by_path(se3, 1.0, 0.1, all_pairs)
        assert [tuple(p) for p in ours.tolist()] == [tuple(p) for p in theirs]
    assert len(ours) > 10


def test_rpe_of_a_rigidly_moved_copy_is_zero_and_known_for_a_stretch():
    ref = random_walk(400, 11, stops=False)
    theta = 0.9
    c, s = math.cos(theta), math.sin(theta)
    rigid = np.column_stack(
        [c * ref[:, 0] - s * ref[:, 1] + 5, s * ref[:, 0] + c * ref[:, 1], ref[:, 2] + theta]
    )
    errors, pairs = pose_errors.rpe(ref, rigid, 5, "frames", all_pairs=True)
    assert len(pairs) == 395 and errors.max() < 1e-12
    stretched = ref * [2.0, 2.0, 1.0]  # twice as far between any two poses
    errors, pairs = pose_errors.rpe(ref, stretched, 1, "frames")
    steps = np.hypot(*np.diff(ref[:, :2], axis=0).T)
    np.testing.assert_allclose(errors, steps, atol=1e-12)


def test_statistics_have_evos_names_and_values():
    stats = pose_errors.statistics([3.0, 4.0])
    assert stats == {
        "rmse": math.sqrt(12.5), "mean": 3.5, "median": 3.5, "std": 0.5,
        "min": 3.0, "max": 4.0, "sse": 25.0,
    }  # fmt: skip
    with pytest.raises(TslamError, match="no errors"):
        pose_errors.statistics([])


def test_bad_requests_are_errors():
    ref = random_walk(10, 1)
    with pytest.raises(TslamError, match="alignment 'se3'"):
        pose_errors.ape(ref, ref, "se3")
    with pytest.raises(TslamError, match="no pairs"):
        pose_errors.rpe(ref, ref, 100, "frames")
    with pytest.raises(TslamError, match="10 reference poses for 9"):
        pose_errors.ape(ref, ref[:9])


def test_the_metrics_command_reports_ape_and_rpe_under_evos_names(tmp_path, capsys):
    import json

    from tslam.cli import main
    from tslam.logs.tum import write_tum

    ref = random_walk(500, 21)
    est = noisy(ref, 22)
    t = np.arange(len(ref), dtype=float) * 0.5
    write_tum(tmp_path / "ref.tum", t, ref)
    write_tum(tmp_path / "est.tum", t, est)
    args = ["metrics", "--est", str(tmp_path / "est.tum"), "--ref", str(tmp_path / "ref.tum")]
    plot = tmp_path / "errors.png"
    more = [
        "--ape",
        "--rpe",
        "--delta",
        "1",
        "--delta-unit",
        "m",
        "--all-pairs",
        "--plot",
        str(plot),
    ]
    assert main([*args, *more, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    from tslam.logs.tum import read_tum

    # the command scores what it read back (TUM's quaternions round the headings)
    (_, ref_back), (_, est_back) = read_tum(tmp_path / "ref.tum"), read_tum(tmp_path / "est.tum")
    ape = pose_errors.statistics(pose_errors.ape(ref_back, est_back, "se2"))
    rpe, pairs = pose_errors.rpe(ref_back, est_back, 1.0, "m", all_pairs=True)
    for name in (*EVO_NAMES, "sse"):
        assert out[f"ape_{name}"] == pytest.approx(ape[name], abs=1e-12)
        assert out[f"rpe_{name}"] == pytest.approx(pose_errors.statistics(rpe)[name], abs=1e-12)
    assert (out["ape_n"], out["rpe_n"], out["ape_alignment"]) == (500, len(pairs), "se2")
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["metrics", "--est", str(tmp_path / "est.tum"), "--ape"]) == 2
    assert "need --ref" in capsys.readouterr().err
