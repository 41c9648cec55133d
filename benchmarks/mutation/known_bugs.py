"""Re-run the ten deliberate bugs of issue 25 against the tests, one at a time, in a scratch copy.

Usage (from the repository root; several minutes, CPU heavy, not part of CI)::

    .venv/bin/python benchmarks/mutation/known_bugs.py [--only NAME] [--keep]

Copies the working tree (without .git, .venv and out/) to a temporary folder, and for each bug
applies one exact text replacement to the copy, runs the named test files there (PYTHONPATH
points at the copy, so the copy is what is imported), records which tests fail and restores
the file. Prints a markdown table: bug, the tests that failed (or "none"). The repository
itself is never modified. A replacement whose text is not found (the code changed) is reported
as "not applied" rather than silently skipped.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PF_TESTS = ["tests/test_models_pinned.py", "tests/test_pf.py"]
METRICS_TESTS = ["tests/test_known_answers.py", "tests/test_metrics.py"]

# (name, file, text in the code, its replacement, test files to run)
BUGS = [
    (
        "zeta as the mean of per-interval ratios",
        "tslam/metrics.py",
        "return float(_ratio(np.sum(q_x), np.sum(q_in)))",
        "return float(np.mean(_ratio(q_x, q_in)))",
        METRICS_TESTS,
    ),
    (
        "pf likelihood floor ignored",
        "tslam/backends/particle_filter/model.py",
        "grid.log_likelihood_tables(l_min, l_max, s.likelihood_floor)",
        "grid.log_likelihood_tables(l_min, l_max, 0.0)",
        PF_TESTS,
    ),
    (
        "pf miss term once per point instead of once per swept arc",
        "tslam/backends/particle_filter/observations.py",
        "    return int(np.shape(sweep.tips)[-2])",
        "    return 1",
        PF_TESTS,
    ),
    (
        "pose graph innovation gate switched off",
        "tslam/backends/pose_graph.py",
        "elif chi2 > s.innovation_chi2:",
        "elif False:",
        ["tests/test_models_pinned.py", "tests/test_pose_graph.py"],
    ),
    (
        "per-whisk noise not scaled by lambda (eq. 1)",
        "tslam/sensors/whisker.py",
        "sigma = noise_level * model.sigma",
        "sigma = model.sigma",
        ["tests/test_models_pinned.py"],
    ),
    (
        "free_reward=penalty-only: the cap's min turned into max",
        "tslam/backends/particle_filter/model.py",
        "log_1mp = np.minimum(log_1mp, np.log1p(-s.p_prior))",
        "log_1mp = np.maximum(log_1mp, np.log1p(-s.p_prior))",
        PF_TESTS,
    ),
    (
        "Omega in evaluate as the median of per-step ratios",
        "tslam/metrics.py",
        'out["omega"] = big_omega(out["E_m"], out["E_in_m"])',
        'out["omega"] = float(np.median(s["omega_n"]))',
        METRICS_TESTS,
    ),
    (
        "likelihood gain dropped in the fast filter only",
        "tslam/backends/particle_filter/filter.py",
        "            gain = s.likelihood_gain * loglik\n",
        "            gain = loglik\n",
        PF_TESTS,
    ),
    (
        "ominus without angle wrapping",
        "tslam/geometry.py",
        "-s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])]",
        "-s * dx + c * dy, b[..., 2] - a[..., 2]]",
        ["tests/test_geometry.py", "tests/test_properties.py", *METRICS_TESTS],
    ),
    (
        "low-variance resampling pointers off by one",
        "tslam/resampling.py",
        "pointers = (rng.random() + np.arange(n)) / n",
        "pointers = (rng.random() + np.arange(1, n + 1)) / n",
        ["tests/test_resampling.py", "tests/test_properties.py"],
    ),
]


def scratch_copy() -> Path:
    dest = Path(tempfile.mkdtemp(prefix="tslam-bugs-"))
    ignore = shutil.ignore_patterns(".git", ".venv", "out", "__pycache__", "*.egg-info")
    shutil.copytree(ROOT, dest / "repo", ignore=ignore)
    return dest / "repo"


def run_tests(copy: Path, tests: list[str]) -> tuple[int, list[str]]:
    present = [t for t in tests if (copy / t).exists()]
    env = {**os.environ, "PYTHONPATH": str(copy)}
    out = subprocess.run(
        [sys.executable, "-m", "pytest", *present, "-q", "-rf", "-p", "no:cacheprovider"],
        cwd=copy, env=env, capture_output=True, text=True,
    )  # fmt: skip
    failed = re.findall(r"^FAILED (\S+)", out.stdout, flags=re.M)
    return out.returncode, failed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the bugs whose name contains this")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copy")
    args = parser.parse_args()
    copy = scratch_copy()
    check = subprocess.run(
        [sys.executable, "-c", "import tslam; print(tslam.__file__)"],
        cwd=copy, env={**os.environ, "PYTHONPATH": str(copy)}, capture_output=True, text=True,
    )  # fmt: skip
    if not check.stdout.strip().startswith(str(copy)):
        print(f"the copy is not what is imported: {check.stdout.strip()}", file=sys.stderr)
        return 1
    rows = []
    try:
        for name, rel, old, new, tests in BUGS:
            if args.only and args.only not in name:
                continue
            path = copy / rel
            original = path.read_text()
            if original.count(old) != 1:
                rows.append((name, rel, "not applied (text not found once)"))
                continue
            path.write_text(original.replace(old, new))
            try:
                code, failed = run_tests(copy, tests)
            finally:
                path.write_text(original)
            if code not in (0, 1):
                summary = f"pytest exit {code}"
            elif not failed:
                summary = "**none**"
            else:
                summary = f"{len(failed)}: " + ", ".join(f"`{f}`" for f in failed[:6])
                summary += ", ..." if len(failed) > 6 else ""
            rows.append((name, rel, summary))
            print(f"{name}: {summary}", file=sys.stderr, flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(copy.parent, ignore_errors=True)
    print("| deliberate bug | file | tests that failed |")
    print("|---|---|---|")
    for name, rel, summary in rows:
        print(f"| {name} | `{rel}` | {summary} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
