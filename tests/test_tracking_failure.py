"""The one definition of a tracking failure (docs/definitions.md, section 7), on known answers."""

import numpy as np
import pytest

from tslam import metrics
from tslam.report import leaderboard


def straight(n=101):
    t = np.arange(n, dtype=float)
    gt = np.zeros((n, 3))
    gt[:, 0] = np.linspace(0.0, 5.0, n)
    return t, gt


def test_a_detour_of_0_4_m_is_a_failure_and_one_of_0_2_m_is_not():
    t, gt = straight()
    for bump, lost in ((0.4, True), (0.2, False)):
        est = gt.copy()
        est[40:60, 1] += bump  # twenty whisks off to one side, then back on track
        m = metrics.evaluate(t, est, reference=(t, gt), odometry=(t, gt))
        assert m["error_max_m"] == pytest.approx(bump, abs=1e-12)
        assert metrics.tracking_failure(m) is lost


def test_the_error_is_unaligned_so_an_offset_run_is_lost_although_E_is_zero():
    # a whole run 0.5 m to the side: the alignment hides it (E = 0), the definition does not
    t, gt = straight()
    est = gt.copy()
    est[:, 1] += 0.5
    m = metrics.evaluate(t, est, reference=(t, gt))
    assert m["E_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["error_max_m"] == pytest.approx(0.5, abs=1e-12)
    assert metrics.tracking_failure(m) is True


def test_the_paper_s_reading_would_differ_where_the_odometry_is_worse():
    # the filter ends 0.6 m off but the odometry 1.2 m off: omega_last = 0.5 (the paper's test
    # passes), yet the robot is lost
    t, gt = straight()
    est, inp = gt.copy(), gt.copy()
    est[:, 1] += np.linspace(0.0, 0.6, len(t)) ** 2 / 0.6
    inp[:, 1] += np.linspace(0.0, 1.2, len(t)) ** 2 / 1.2
    m = metrics.evaluate(t, est, reference=(t, gt), odometry=(t, inp))
    assert m["omega_last"] < 1
    assert metrics.tracking_failure(m) is True


def test_exactly_at_the_threshold_is_not_a_failure_and_undefined_is_none():
    assert metrics.tracking_failure({"error_max_m": metrics.LOST_ERROR_M}) is False
    assert metrics.tracking_failure({"error_max_m": 0.30001}) is True
    assert metrics.tracking_failure({}) is None
    assert metrics.tracking_failure({"error_max_m": float("nan")}) is None


def test_the_leaderboard_counts_the_same_failures(tmp_path):
    def rec(run_id, err, omega_last):
        m = {"omega": 0.5, "omega_last": omega_last, "error_max_m": err}
        return {
            "run_id": run_id,
            "log": "sim:l-room:attention:100@101",
            "method": "pf",
            "status": "ok",
            "result": {"metrics": m, "timing": {}, "peak_rss_mb": 1.0},
        }

    # lost by the definition: 0.5 and 0.31; the paper's omega_last would say 2 and 3
    records = [rec("a", 0.5, 0.2), rec("b", 0.31, 0.9), rec("c", 0.1, 2.0), rec("d", 0.29, 3.0)]
    columns, rows = leaderboard.leaderboard_tables(records, timing=False)["per_world"]
    row = dict(zip(columns, rows[0], strict=True))
    assert row["lost"] == "50 %"
    # a store without the metric says nothing rather than guessing
    for r in records:
        r["result"]["metrics"].pop("error_max_m", None)
    columns, rows = leaderboard.leaderboard_tables(records, timing=False)["per_world"]
    assert dict(zip(columns, rows[0], strict=True))["lost"] == "-"
