"""Mutation testing of tslam's core maths with cosmic-ray, one module at a time, in a scratch copy.

Usage (from the repository root; CPU heavy, minutes to an hour a module; not part of CI)::

    .venv/bin/pip install -c constraints.txt -e '.[mutation]'
    .venv/bin/python benchmarks/mutation/run.py [MODULE ...] [--count-only]

MODULE is a key of ``MODULES`` (``resampling``, ``geometry``, ``metrics``, ``pf-model``,
``pf-grid``, ``graph-gates``); default: the first three. For each, the committed tree at
``--commit`` (default HEAD; ``git archive``, so other agents' uncommitted edits are not in it)
is unpacked to a temporary folder, cosmic-ray's session is initialised over the module, and
every mutant is applied in the copy and judged by the module's test files (run with PYTHONPATH
pointing at the copy, hypothesis at TSLAM_HYPOTHESIS_EXAMPLES=10). Where a target names
``regions`` (functions, ``Class.method``, optionally ``@text``: from the first line holding
``text`` to the function's end), their line ranges are found in the copy with ``ast`` and
cosmic-ray's own line filter (``cr-filter-lines``) skips every mutant outside them. The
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
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results"
BIN = Path(sys.executable).parent

ADDED = ["tests/test_edge_cases.py"]  # the kills of the survivors (survivors.md)
PINNED = "tests/test_models_pinned.py"
AGREES = "tests/test_pf.py::test_fast_filter_agrees_with_reference"


class Target(NamedTuple):
    module: str  # the file mutated
    old_tests: list  # its tests from before issue 25 (files or pytest node ids)
    new_tests: list  # the tests added since
    every: int = 1  # run every k-th mutant (see sample)
    regions: tuple = ()  # functions whose lines alone are mutated (empty: the whole file)
    env: tuple = ()  # extra environment of the test runs, (name, value) pairs


#: The pf's model under NUMBA_DISABLE_JIT=1: its kernels then run as plain Python, so a mutant
#: of a kernel's file does not recompile it (a third of each run); the selected tests pass
#: the same either way (checked, docs/testing.md). The agreement cases are the grid-map ones
#: (settings 0-6; 7-12 are the clearance model, which is not mutated).
NO_JIT = (("NUMBA_DISABLE_JIT", "1"),)
PF_OLD = ["tests/test_grid.py", *(f"{AGREES}[settings{i}]" for i in range(7))]
#: The clearance model's agreement cases: pre-existing, not in the before selection; the after
#: phase of pf-model runs them for the clearance branches inside build_model and _move.
CLEARANCE = [f"{AGREES}[settings{i}]" for i in range(7, 13)]
MODULES = {
    "resampling": Target("tslam/resampling.py", ["tests/test_resampling.py"],
                         ["tests/test_properties.py", *ADDED]),
    "geometry": Target("tslam/geometry.py", ["tests/test_geometry.py"],
                       ["tests/test_properties.py", *ADDED], 4),
    "metrics": Target("tslam/metrics.py", ["tests/test_metrics.py"],
                      ["tests/test_known_answers.py", *ADDED], 3),
    # the likelihood tables, the per-whisk likelihood (floor, miss term), the blob and the
    # free-space update of the maps
    "pf-grid": Target("tslam/grid.py", PF_OLD, [PINNED], 12, (
        "units_from_probability", "probability_from_units", "log_likelihood_tables",
        "blob_kernel", "SharedGrids.log_likelihood", "SharedGrids.fuse", "_cell_value",
        "_log_likelihood", "_fuse_free", "_fuse_groups"), NO_JIT),
    # the model built from the settings (floor, penalty-only cap, free weight, blob peak,
    # free step), the gain and the weights, the motion noise. The file before it became the
    # package tslam/backends/particle_filter/ (functions moved unchanged): --commit ea16562
    "pf-model": Target("tslam/backends/particle_filter.py", PF_OLD, [PINNED, *CLEARANCE], 4, (
        "effective_free_weight", "build_model", "free_group_size", "motion",
        "noisy_increments", "normalised_log_weights", "ParticleFilter._move",
        "ParticleFilter._weigh", "ParticleFilter._fuse"), NO_JIT),
    # the loop's verification gates (score, information, overlap, ambiguity, innovation
    # chi-square) and the pairwise consistency gate; JIT on (the matcher's kernels are in
    # other files, so their cache stays valid)
    "graph-gates": Target("tslam/backends/pose_graph.py", ["tests/test_pose_graph.py"],
                          [PINNED], 8, (
        "PoseGraph._match@if not np.all(np.isfinite(r.covariance))", "PoseGraph._admit",
        "PoseGraph._consistent", "PoseGraph._expire", "_on_ridge", "_pose_error",
        "to_k_frame")),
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
LINES = """
[cosmic-ray.filters.line-filter]
lines = {{ "{module}" = [{ranges}] }}
"""


def region_lines(path: Path, regions) -> list[tuple[int, int]]:
    """The line ranges ``(first, last)`` of ``regions`` in the Python file ``path``: a
    function's ``def`` line to its last (decorators excluded), or from its first line holding
    ``@text``'s text. Raises if a region is not found (the file moved on)."""
    import ast

    text = path.read_text()
    lines = text.splitlines()
    spans = {}
    for node in ast.parse(text).body:
        inner = node.body if isinstance(node, ast.ClassDef) else []
        for fn in [node, *inner]:
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                name = fn.name if fn is node else f"{node.name}.{fn.name}"
                spans[name] = (fn.lineno, fn.end_lineno)
    out = []
    for region in regions:
        name, _, marker = region.partition("@")
        if name not in spans:
            raise SystemExit(f"{path}: no function {name!r}")
        first, last = spans[name]
        if marker:
            hits = [n for n in range(first, last + 1) if marker in lines[n - 1]]
            if not hits:
                raise SystemExit(f"{path}: {name} has no line holding {marker!r}")
            first = hits[0]
        out.append((first, last))
    return out


def scratch_copy(commit: str) -> tuple[Path, str]:
    """The committed tree at ``commit`` unpacked to a temporary folder; with its full hash."""
    sha = subprocess.run(
        ["git", "rev-parse", commit], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()
    dest = Path(tempfile.mkdtemp(prefix="tslam-mutation-")) / "repo"
    dest.mkdir()
    archive = subprocess.run(["git", "archive", sha], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest, sha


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


def count_pending(session: Path) -> int:
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(session), WorkDB.Mode.open) as db:
        return sum(1 for _ in db.pending_work_items)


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
    key: str,
    phase: str,
    count_only: bool,
    timeout: float,
    recheck: bool = False,
    commit: str = "HEAD",
    tests_from: str | None = None,
) -> dict:
    """``phase="before"``: the module's sample judged by its tests from before issue 25;
    ``"after"``: the survivors of the before phase judged by those and the tests added since
    (a superset, so a mutant killed before stays killed); with ``recheck``, only the survivors
    of the last after phase (after adding tests that kill some of them)."""
    target = MODULES[key]
    module, old_tests, new_tests, every = target[:4]
    # the new tests first: with -x a mutant they kill stops there (the old ones let it live)
    tests = old_tests if phase == "before" else new_tests + old_tests
    only = None
    if phase == "after":
        source = "after" if recheck else "before"
        only = json.loads((RESULTS / f"{key}-{source}.json").read_text())["survivor_specs"]
    copy, sha = scratch_copy(commit)
    if not (copy / module).exists():
        shutil.rmtree(copy.parent, ignore_errors=True)
        raise SystemExit(f"{module} is not in commit {sha[:8]}: pass --commit (MODULES' note)")
    if tests_from is not None:  # the code as mutated before, the new tests as they are now
        # only the files of new tests (test_pf.py's cases stay as the code had them)
        old_files = {t.split("::")[0] for t in old_tests}
        for path in {t.split("::")[0] for t in new_tests} - old_files:
            text = subprocess.run(
                ["git", "show", f"{tests_from}:{path}"], cwd=ROOT, capture_output=True,
                check=True,
            ).stdout  # fmt: skip
            (copy / path).write_bytes(text)
    env = {**os.environ, "PYTHONPATH": str(copy), "TSLAM_HYPOTHESIS_EXAMPLES": "10"}
    env.update(dict(target.env))
    present = " ".join(t for t in tests if (copy / t.split("::")[0]).exists())
    cfg = copy / "mutation.toml"
    config = CONFIG.format(module=module, timeout=timeout, python=sys.executable, tests=present)
    ranges = region_lines(copy / module, target.regions) if target.regions else []
    if ranges:
        config += LINES.format(module=module, ranges=", ".join(f'"{a}-{b}"' for a, b in ranges))
    cfg.write_text(config)
    session = copy / "session.sqlite"
    try:
        out = cosmic(copy, env, "init", str(cfg), str(session))
        if out.returncode:
            raise SystemExit(f"cosmic-ray init failed: {out.stderr[-2000:]}")
        if ranges:
            out = subprocess.run(
                [str(BIN / "cr-filter-lines"), str(session), "--config", str(cfg)],
                cwd=copy, env=env, capture_output=True, text=True,
            )  # fmt: skip
            if out.returncode:
                raise SystemExit(f"cr-filter-lines failed: {out.stderr[-2000:]}")
        in_regions = count_pending(session)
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
            elif outcome == "killed" and result.get("output") == "timeout":
                outcome = "killed (timeout)"
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            if outcome == "survived":
                survived.append((item, result))
        summary = {
            "module": module,
            "phase": phase,
            "tests": tests,
            "commit": sha,
            "new_tests_from": tests_from,
            "mutants": len(rows),
            "regions": [
                f"{r} (lines {a}-{b})" for r, (a, b) in zip(target.regions, ranges, strict=True)
            ],
            "in_regions": in_regions,
            "env": dict(target.env),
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
    parser.add_argument("--commit", default="HEAD", help="the commit mutated (git archive)")
    parser.add_argument(
        "--tests-from",
        help="after phase: the new tests' files from this commit instead (the code at --commit, "
        "which must be the before phase's: survivors are named by line)",
    )
    args = parser.parse_args()
    for key in args.modules:
        if key not in MODULES:
            parser.error(f"unknown module {key!r}: one of {', '.join(MODULES)}")
        summary = run_module(
            key, args.phase, args.count_only, args.timeout, args.recheck, args.commit,
            args.tests_from,
        )  # fmt: skip
        summary.pop("survivor_specs")
        print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
