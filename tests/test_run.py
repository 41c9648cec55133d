"""One run to one self-describing result folder, and back unchanged."""

import json
from pathlib import Path

import numpy as np
import pydantic
import pytest

from tslam import __version__, metrics
from tslam.backends.base import GridMap
from tslam.geometry import compose
from tslam.robot.simulator import simulate_to_file
from tslam.run import RunResult, run


class Smoothing:
    """A back-end with every optional part: noisy dead reckoning (so the seed matters), a
    "smoothed" estimate (the online poses, halfway to the origin), a map and diagnostics."""

    class Settings(pydantic.BaseModel):
        jitter: float = 0.01

    def __init__(self, context, rng, jitter):
        self.pose, self.rng, self.jitter = np.array(context.initial_pose, float), rng, jitter
        self.poses = []

    def step(self, step):
        self.pose = compose(self.pose, step.odometry) + self.rng.normal(0, self.jitter, 3)
        self.poses.append(self.pose)
        return self.pose

    def smoothed(self):
        return 0.5 * np.array(self.poses)

    def map(self):
        return GridMap(np.linspace(0, 1, 12).reshape(3, 4), np.array([-1.0, 2.0]), 0.05)

    def diagnostics(self):
        return {"n_steps_seen": len(self.poses), "note": "ok"}

    def covariance(self):
        return np.diag([1.0, 2.0, 3.0]) * self.jitter**2 * len(self.poses)


METHOD = f"{__name__}:Smoothing"


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "short.npz"
    return simulate_to_file(n_whisks=80, seed=3, out=out)


def test_a_result_holds_what_the_run_was_and_did(short_log):
    res = run(short_log, METHOD, settings={"jitter": 0.02}, noise_level=0.5, seed=9)
    assert res.method == METHOD and res.seed == 9 and res.noise_level == 0.5
    assert res.settings == {"jitter": 0.02}
    assert res.poses.shape == res.poses_smoothed.shape == (80, 3) == res.ground_truth.shape
    np.testing.assert_array_equal(res.poses_smoothed, 0.5 * res.poses)
    assert res.map.probability.shape == (3, 4)
    assert res.diagnostics == {"n_steps_seen": 80, "note": "ok"}
    assert {"omega", "E_m", "zeta_1800s"} <= set(res.metrics) and res.metrics_smoothed
    assert {"ms_per_step_median", "ms_per_step_p95", "total_s", "smoothing_s"} <= set(res.timing)
    assert res.versions["tslam"] == __version__ and res.versions["numpy"] == np.__version__
    assert res.step_times_ms.shape == (80,) and res.peak_rss_mb > 0
    # covariance(): recorded after every step, scored against the truth
    k = np.arange(1, 81)[:, None, None]
    np.testing.assert_allclose(res.covariances, np.diag([1.0, 2.0, 3.0]) * 0.02**2 * k)
    nees = metrics.consistency(res.poses, res.covariances, res.ground_truth)
    assert {key: res.metrics[key] for key in nees} == nees


class Still:
    """The least back-end: stays where it starts (no covariance())."""

    def __init__(self, context, rng):
        self.pose = np.array(context.initial_pose, float)

    def step(self, step):
        return self.pose


def test_a_back_end_without_covariance_has_no_consistency_figures(short_log):
    res = run(short_log, f"{__name__}:Still", max_steps=20)
    assert res.covariances is None and "nees_mean" not in res.metrics


def test_same_seed_same_numbers_and_another_seed_others(short_log):
    a = run(short_log, METHOD, seed=4, max_steps=40)
    b = run(short_log, METHOD, seed=4, max_steps=40)
    c = run(short_log, METHOD, seed=5, max_steps=40)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)
    assert not np.array_equal(a.poses, c.poses)
    assert len(a.t) == 40


def _same(a: RunResult, b: RunResult):
    assert json.dumps(a.summary(), sort_keys=True) == json.dumps(b.summary(), sort_keys=True)
    names = ("t", "poses", "poses_smoothed", "ground_truth", "odometry", "step_times_ms")
    for name in (*names, "covariances"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), name
    if a.map is None:
        assert b.map is None
    else:
        np.testing.assert_array_equal(a.map.probability, b.map.probability)
        np.testing.assert_array_equal(a.map.origin, b.map.origin)
        assert a.map.resolution == b.map.resolution


@pytest.mark.parametrize("method", [METHOD, "dead-reckoning"])
def test_save_then_load_gives_the_result_back_unchanged(short_log, tmp_path, method):
    res = run(short_log, method, noise_level=0.75, seed=2)
    folder = res.save(tmp_path / "r")
    back = RunResult.load(folder)
    _same(res, back)
    # and saving what was loaded writes the same files
    back.save(tmp_path / "again")
    for name in sorted(p.name for p in folder.iterdir()):
        if name.endswith((".json", ".tum")):
            assert (folder / name).read_bytes() == (tmp_path / "again" / name).read_bytes(), name
    assert (folder / "map.npz").exists() == (res.map is not None)
    assert (folder / "poses_smoothed.tum").exists() == (res.poses_smoothed is not None)


def test_loading_a_folder_that_is_not_a_result_is_a_clear_error(tmp_path):
    from tslam.errors import TslamError

    with pytest.raises(TslamError, match="not a readable run result"):
        RunResult.load(tmp_path)


def test_the_code_fingerprint_follows_the_sources_and_not_the_file_order(tmp_path):
    import tslam
    from tslam.run import code_fingerprint, versions

    a, b = tmp_path / "a", tmp_path / "b"
    for root, order in ((a, ("x.py", "sub/y.py")), (b, ("sub/y.py", "x.py"))):
        for name in order:  # the same files, made in another order
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_text(f"# {name}\nVALUE = 1\n")
    assert code_fingerprint(a) == code_fingerprint(b)
    (b / "notes.txt").write_text("not code")
    assert code_fingerprint(a) == code_fingerprint(b)
    (b / "sub" / "y.py").write_text("# sub/y.py\nVALUE = 2\n")
    assert code_fingerprint(a) != code_fingerprint(b)
    (b / "sub" / "y.py").write_text("# sub/y.py\nVALUE = 1\n")
    assert code_fingerprint(a) == code_fingerprint(b)
    (b / "sub" / "y.py").rename(b / "sub" / "z.py")  # same bytes, another module
    assert code_fingerprint(a) != code_fingerprint(b)
    own = code_fingerprint(Path(tslam.__file__).parent)
    assert versions()["tslam_code"] == code_fingerprint() == own
    assert len(own) == 16 and int(own, 16) >= 0


def test_an_outside_back_end_is_fingerprinted_by_its_file_as_first_run(
    tmp_path, monkeypatch, short_log
):
    """``method_fingerprint``: None inside tslam; for ``module:Class`` from elsewhere the
    SHA-256 of its file, fixed at the first call in a process (the code it then runs), while
    ``fresh`` follows the file; a run records it in ``versions.method_code``."""
    import hashlib
    import sys

    from tslam.run import method_fingerprint

    assert method_fingerprint("pf") is None
    assert method_fingerprint("tslam.backends.dead_reckoning:DeadReckoning") is None
    source = tmp_path / "outside_backend_fp.py"
    source.write_text(
        "import numpy as np\nfrom tslam.geometry import compose\n\n\nclass Walk:\n"
        "    def __init__(self, context, rng):\n"
        "        self.pose = np.array(context.initial_pose, float)\n\n"
        "    def step(self, step):\n"
        "        self.pose = compose(self.pose, step.odometry)\n        return self.pose\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "outside_backend_fp", raising=False)
    name = "outside_backend_fp:Walk"
    first = method_fingerprint(name)
    assert first == hashlib.sha256(source.read_bytes()).hexdigest()[:16]
    res = run(short_log, name, {}, 1.0, max_steps=20)
    assert res.versions["method_code"] == first
    assert run(short_log, "dead-reckoning", {}, 1.0, max_steps=20).versions["method_code"] is None
    source.write_text(source.read_text() + "# edited\n")
    assert method_fingerprint(name) == first  # this process still runs the code it imported
    assert method_fingerprint(name, fresh=True) not in (None, first)


def test_a_run_reports_its_own_peak_memory_not_the_process_peak_so_far():
    """A sweep worker runs many runs: each reports the peak of its own run, not that of an
    earlier, larger one in the same process."""
    from tslam import run as run_module

    if not run_module.reset_peak_rss():
        pytest.skip("this system cannot reset a process's peak resident size")
    big = np.ones(300 * 2**20 // 8)  # 300 MiB, touched
    before = run_module.peak_rss_mb()
    del big
    res = run_module.run("shrewbot-arena", "dead-reckoning", max_steps=50)
    assert 0 < res.peak_rss_mb < before - 200
