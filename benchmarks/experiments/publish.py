"""Run the paper's experiments and publish them as docs/results.md.

    python benchmarks/experiments/publish.py run NAME [--realisations R] [--workers W]
    python benchmarks/experiments/publish.py run-all [--realisations R] [--workers W]
    python benchmarks/experiments/publish.py store SWEEP_DIR NAME
    python benchmarks/experiments/publish.py page

``run`` runs ``benchmarks/experiments/NAME.yaml`` with ``tslam bench`` into ``out/exp/NAME``
(resumable: run it again after an interruption), then stores it (``store``); ``page``
regenerates the page and its figures from the stored results alone
(``benchmarks/experiments/results_page.py``, this repository's tooling, not the package's).
``suite`` is the tactile suite (``benchmarks/sweeps/tactile_suite.yaml``): its section of the
page is the leaderboard over all its logs.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
ORDER = ("localisation", "mapping", "params", "slam", "graph", "behaviour", "suite")


def _results_page():
    """``results_page.py``, beside this script: this repository's tooling, not the package's."""
    spec = importlib.util.spec_from_file_location("results_page", HERE / "results_page.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(name: str, realisations: int | None, workers: int | None) -> None:
    results_page = _results_page()

    spec = results_page.spec_path(name)
    if not spec.exists():
        sys.exit(f"publish: no sweep file {spec}")
    out = REPO / "out" / "exp" / name
    cmd = [sys.executable, "-m", "tslam.cli", "bench", str(spec), "--out", str(out)]
    if realisations is not None:
        cmd += ["--realisations", str(realisations)]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    print("+", " ".join(cmd), flush=True)
    code = subprocess.call(cmd, cwd=REPO)
    if code not in (0, 1):  # 1: some runs failed (recorded in the store); still publishable
        sys.exit(code)
    print("stored", results_page.store(out, name))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("run", "run-all"):
        q = sub.add_parser(name)
        if name == "run":
            q.add_argument("name", choices=ORDER)
        q.add_argument("--realisations", type=int, default=None, help="override the file's")
        q.add_argument("--workers", type=int, default=None)
    q = sub.add_parser("store")
    q.add_argument("sweep_dir")
    q.add_argument("name", choices=ORDER)
    sub.add_parser("page")
    args = p.parse_args(argv)

    results_page = _results_page()

    if args.cmd == "run":
        run(args.name, args.realisations, args.workers)
    elif args.cmd == "run-all":
        for name in ORDER:
            run(name, args.realisations, args.workers)
    elif args.cmd == "store":
        print("stored", results_page.store(args.sweep_dir, args.name))
    if args.cmd in ("run", "run-all", "page"):
        print("wrote", results_page.build_page())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
