"""Mutation testing of tslam's core maths with cosmic-ray, one module at a time, in a scratch copy.

Usage (from the repository root; CPU heavy, minutes to an hour a module; not part of CI)::

    .venv/bin/pip install -c constraints.txt -e '.[mutation]'
    .venv/bin/python benchmarks/mutation/run.py [MODULE ...] [--count-only]

MODULE is a key of ``MODULES`` (``resampling``, ``geometry``, ``metrics``, ``pf-model``,
``graph-gates``); default: the first three. For each, the working tree is copied (without
.git, .venv and out/) to a temporary folder, cosmic-ray's session is initialised over the
module, and every mutant is applied in the copy and judged by the module's test files (run
with PYTHONPATH pointing at the copy, hypothesis at TSLAM_HYPOTHESIS_EXAMPLES=10). The
repository itself is never modified. Results go to ``benchmarks/mutation/results/``:
``<module>.json`` (counts) and ``<module>-survivors.md`` (each surviving mutant's line,
operator and diff), to be triaged in ``benchmarks/mutation/survivors.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results"
BIN = Path(sys.executable).parent

ADDED = ["tests/test_edge_cases.py"]  # the kills of the survivors (survivors.md)
# module key -> (file mutated, its tests before issue 25, the tests added since, every k-th run)
MODULES = {
    "resampling": ("tslam/resampling.py", ["tests/test_resampling.py"],
                   ["tests/test_properties.py", *ADDED], 1),
    "geometry": ("tslam/geometry.py", ["tests/test_geometry.py"],
                 ["tests/test_properties.py", *ADDED], 4),
    "metrics": ("tslam/metrics.py", ["tests/test_metrics.py"],
                ["tests/test_known_answers.py", *ADDED], 3),
}  # fmt: skip
#: Binary-operator mutants whose new operator is bitwise, a shift, a floor division, a modulo or
#: a power. Except in integer index arithmetic these raise a TypeError on floats or swamp the
#: value, and are killed by any test that calls the line; on a machine of 2 shared cores they
#: are not run where a module is sampled (k > 1), so the run's time goes to the subtle ones.
COARSE = re.compile(
    r"ReplaceBinaryOperator_\w+_(BitOr|BitAnd|BitXor|LShift|RShift|FloorDiv|Mod|Pow)$"
)

CONFIG = """\
[cosmic-ray]
module-path = "{module}"
timeout = {timeout}
excluded-modules = []
test-command = "{python} -m pytest -x -q -p no:cacheprovider {tests}"

[cosmic-ray.distributor]
name = "local"
"""


def scratch_copy() -> Path:
    dest = Path(tempfile.mkdtemp(prefix="tslam-mutation-"))
    ignore = shutil.ignore_patterns(".git", ".venv", "out", "build", "__pycache__", "*.egg-info")
    shutil.copytree(ROOT, dest / "repo", ignore=ignore)
    return dest / "repo"


def cosmic(copy: Path, env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "cosmic-ray"), *args], cwd=copy, env=env, capture_output=True, text=True
    )


def survivors_report(key: str, module: str, rows: list) -> str:
    lines = [f"# Surviving mutants of `{module}` ({key})", ""]
    for item, result in rows:
        for m in item["mutations"]:
            start = m["start_pos"]
            lines.append(f"## line {start[0]}: {m['operator_name']} #{m['occurrence']}")
        lines += ["", "```diff", (result.get("diff") or "").strip(), "```", ""]
    return "\n".join(lines)


def spec_key(m) -> list:
    return [m.operator_name, m.start_pos[0], m.start_pos[1], m.occurrence]


def sample(session: Path, every: int, only: list | None = None) -> int:
    """Mark as skipped all but a deterministic sample of the session's mutants: with
    ``every > 1``, the coarse ones are dropped and every ``every``-th of the rest (in order of
    operator, line, column, occurrence) is kept; with ``only`` (a list of ``spec_key``s),
    just those. Returns the number kept."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(str(session), WorkDB.Mode.open) as db:
        items = sorted(db.pending_work_items, key=lambda w: [spec_key(m) for m in w.mutations])
        if only is not None:
            keep = {w.job_id for w in items if [spec_key(m) for m in w.mutations] in only}
        elif every <= 1:
            return len(items)
        else:
            fine = [
                w for w in items if not any(COARSE.search(m.operator_name) for m in w.mutations)
            ]
            keep = {w.job_id for w in fine[::every]}
        for w in items:
            if w.job_id not in keep:
                db.set_result(w.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
        return len(keep)


def run_module(
    key: str, phase: str, count_only: bool, timeout: float, recheck: bool = False
) -> dict:
    """``phase="before"``: the module's sample judged by its tests from before issue 25;
    ``"after"``: the survivors of the before phase judged by those and the tests added since
    (a superset, so a mutant killed before stays killed); with ``recheck``, only the survivors
    of the last after phase (after adding tests that kill some of them)."""
    module, old_tests, new_tests, every = MODULES[key]
    tests = old_tests if phase == "before" else old_tests + new_tests
    only = None
    if phase == "after":
        source = "after" if recheck else "before"
        only = json.loads((RESULTS / f"{key}-{source}.json").read_text())["survivor_specs"]
    copy = scratch_copy()
    env = {**os.environ, "PYTHONPATH": str(copy), "TSLAM_HYPOTHESIS_EXAMPLES": "10"}
    present = " ".join(t for t in tests if (copy / t).exists())
    cfg = copy / "mutation.toml"
    cfg.write_text(
        CONFIG.format(module=module, timeout=timeout, python=sys.executable, tests=present)
    )
    session = copy / "session.sqlite"
    try:
        out = cosmic(copy, env, "init", str(cfg), str(session))
        if out.returncode:
            raise SystemExit(f"cosmic-ray init failed: {out.stderr[-2000:]}")
        n_run = sample(session, every, only)
        t0 = time.time()
        if not count_only:
            out = cosmic(copy, env, "baseline", str(cfg))
            if out.returncode:
                raise SystemExit(f"the tests fail without mutation: {out.stderr[-2000:]}")
            out = cosmic(copy, env, "exec", str(cfg), str(session))
            if out.returncode:
                raise SystemExit(f"cosmic-ray exec failed: {out.stderr[-2000:]}")
        dump = cosmic(copy, env, "dump", str(session)).stdout.splitlines()
        rows = [json.loads(line) for line in dump if line.strip()]
        rows.sort(key=lambda r: [[m["operator_name"], *m["start_pos"]] for m in r[0]["mutations"]])
        outcomes: dict[str, int] = {}
        survived = []
        for item, result in rows:
            outcome = "pending" if result is None else result.get("test_outcome") or "none"
            if result is not None and result.get("worker_outcome") not in (None, "normal"):
                outcome = result["worker_outcome"]
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            if outcome == "survived":
                survived.append((item, result))
        summary = {
            "module": module,
            "phase": phase,
            "tests": tests,
            "mutants": len(rows),
            "sampled": {"every": every, "run": n_run},
            "outcomes": outcomes,
            "survived": len(survived),
            "seconds": round(time.time() - t0, 1),
            "survivor_specs": [
                [[m["operator_name"], *m["start_pos"], m["occurrence"]] for m in item["mutations"]]
                for item, _ in survived
            ],
        }
        if not count_only:
            RESULTS.mkdir(exist_ok=True)
            (RESULTS / f"{key}-{phase}.json").write_text(json.dumps(summary, indent=1) + "\n")
            (RESULTS / f"{key}-{phase}-survivors.md").write_text(
                survivors_report(key, module, survived)
            )
        return summary
    finally:
        shutil.rmtree(copy.parent, ignore_errors=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", default=["resampling", "geometry", "metrics"])
    parser.add_argument("--phase", choices=["before", "after"], default="after")
    parser.add_argument("--count-only", action="store_true", help="count mutants, run nothing")
    parser.add_argument(
        "--recheck", action="store_true", help="after phase: only the last after's survivors"
    )
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per test run")
    args = parser.parse_args()
    for key in args.modules:
        if key not in MODULES:
            parser.error(f"unknown module {key!r}: one of {', '.join(MODULES)}")
        summary = run_module(key, args.phase, args.count_only, args.timeout, args.recheck)
        summary.pop("survivor_specs")
        print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
