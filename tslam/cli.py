"""The ``tslam`` command: argument parsing only; every command calls library functions.

Exit status: 0 on success, 2 for usage errors (bad arguments, unknown methods or settings),
1 for failures (unreadable files, a run that fails). Errors are one line on stderr; ``--debug``
shows the traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import warnings
from pathlib import Path

from tslam import __version__, commands
from tslam.errors import UsageError, describe, doing


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", commands.DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        return commands.show_default(super().add_argument(*args, **kwargs))

    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def _parse_sets(items: list[str] | None) -> dict:
    settings = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects name=value, got {item!r}")
        settings[key.strip()] = _literal(value.strip())
    return settings


def _literal(text: str):
    """'3' -> 3, '0.1' -> 0.1, 'true' -> True, anything else stays a string."""
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def _print_json(obj) -> None:
    """Strict JSON: NaN and infinities (undefined figures) are written as null."""
    from tslam.run import jsonable

    print(json.dumps(jsonable(obj, nonfinite=None), indent=2, sort_keys=True, allow_nan=False))


def _at_least(minimum: int):
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is less than {minimum}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


def _finite(lo: float = -math.inf, hi: float = math.inf, above: float | None = None):
    """An argparse type: a finite number in ``[lo, hi]``, and ``> above`` where given."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value:g} is outside [{lo:g}, {hi:g}]")
        if above is not None and not value > above:
            raise argparse.ArgumentTypeError(f"{value:g} is not greater than {above:g}")
        return value

    parse.__name__ = "number"
    return parse


def _nonempty(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty name")
    return text


def _refuse_existing_file(path, overwrite: bool) -> None:
    """Before any work: an output file that exists is kept unless ``--overwrite``."""
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise UsageError(f"--out {target} is a folder, not a file")
    if target.exists() and not overwrite:
        raise UsageError(f"--out {target} exists; give --overwrite to replace it")


# ---------------------------------------------------------------- run
def _add_run(sub):
    p = sub.add_parser("run", help="run one method on one log")
    p.add_argument("--method", required=True, help="pf, graph, dead-reckoning or module:Class")
    p.add_argument(
        "--log",
        required=True,
        type=_nonempty,
        help="a whisker log (.npz), a CARMEN log, a ROS bag (.bag, .db3, .mcap, a ROS 2 bag "
        "folder) or a dataset name",
    )
    p.add_argument("--scan-topic", help="a ROS bag's LaserScan topic (default /scan)")
    p.add_argument("--odom-topic", help="a ROS bag's Odometry or tf topic (default /odom)")
    p.add_argument(
        "--noise-level",
        type=_finite(0.0, 1.0),
        default=None,
        help="the paper's lambda, in [0, 1] (default 1)",
    )
    p.add_argument(
        "--particles", type=_at_least(1), default=None, help="n_particles (particle filter)"
    )
    p.add_argument("--seed", type=_at_least(0), default=0)
    p.add_argument("--relations", default=None, help="reference relations (CARMEN logs)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="any other setting")
    p.add_argument("--out", required=True, type=_nonempty, help="output folder")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out (its files are removed first)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--preset",
        help="a named bundle of settings (tslam list presets); --set and --particles win",
    )
    p.set_defaults(func=_cmd_run)


def _cmd_run(args) -> int:
    from tslam import run as run_mod
    from tslam.report.tables import metrics_table

    settings = _parse_sets(args.set)
    if args.particles is not None:
        settings["n_particles"] = args.particles
    run_mod.check_out_folder(args.out, overwrite=args.overwrite)  # before the run, not after
    log = args.log
    topics = {"scan_topic": args.scan_topic, "odom_topic": args.odom_topic}
    topics = {key: value for key, value in topics.items() if value}
    if topics:
        from tslam import sources

        log = sources.open_source(log, args.noise_level, args.relations, topics=topics)
    commands.prepare_logs([args.log], progress=not args.quiet)
    result = run_mod.run(
        log,
        args.method,
        settings=settings,
        noise_level=args.noise_level,
        seed=args.seed,
        relations=args.relations,
        progress=not args.quiet,
        preset=args.preset,
    )
    with doing(f"writing {args.out}"):
        result.save(args.out, overwrite=args.overwrite)
    print(metrics_table(result))
    print(f"wrote {args.out}")
    return 0


# ---------------------------------------------------------------- metrics
def _add_metrics(sub):
    p = sub.add_parser("metrics", help="score a trajectory (TUM) against references")
    p.add_argument("--est", required=True, help="estimated trajectory, TUM format")
    p.add_argument("--ref", help="ground truth, TUM format")
    p.add_argument("--relations", help="reference relations file (t1 t2 x y z roll pitch yaw)")
    p.add_argument("--odometry", help="the input (dead-reckoning) trajectory, TUM format")
    p.add_argument(
        "--zeta-interval", type=_finite(above=0.0), default=1800.0, help="T_zeta, seconds (> 0)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    commands.add_pose_error_options(p)
    p.set_defaults(func=_cmd_metrics)


def _cmd_metrics(args) -> int:
    from tslam import metrics
    from tslam.logs import relations, tum
    from tslam.run import explained_metrics

    def read(path, reader):
        with doing(f"reading {path}"):
            return reader(path) if path else None

    t_est, est = read(args.est, tum.read_tum)
    ref = read(args.ref, tum.read_tum)
    odo = read(args.odometry, tum.read_tum)
    rel = read(args.relations, relations.read_relations)
    with doing(f"scoring {args.est}"):
        out = explained_metrics(
            metrics.evaluate,
            t_est,
            est,
            reference=ref,
            odometry=odo,
            relations=rel,
            zeta_interval_s=args.zeta_interval,
        )
        out.update(commands.pose_error_report(args, (t_est, est), ref))
    reasons: dict[str, list[str]] = {}
    for key, why in out.get("undefined", {}).items():
        reasons.setdefault(why, []).append(key)
    for why, keys in reasons.items():
        more = f" and {len(keys) - 1} more" if len(keys) > 1 else ""
        logging.getLogger("tslam.cli").warning("%s%s undefined: %s", keys[0], more, why)
    if args.json:
        _print_json(out)
    else:
        undefined = out.pop("undefined", {})
        for key in sorted(out):
            note = f"  (undefined: {undefined[key]})" if key in undefined else ""
            print(f"{key:32s} {out[key]}{note}")
    return 0


# ---------------------------------------------------------------- simulate / stats
def _add_simulate(sub):
    p = sub.add_parser("simulate", help="simulate a whiskered robot and write a whisker log")
    p.add_argument(
        "--arena",
        default="shrewbot-arena",
        help="a packaged arena or map name, an arena JSON or a map_server YAML file",
    )
    p.add_argument("--array", default="shrewbot", help="a packaged whisker array name or a file")
    p.add_argument(
        "--behaviour", default="attention", help="attention, wall-following or exploration"
    )
    p.add_argument("--whisks", type=_at_least(1), default=2857)
    p.add_argument("--seed", type=_at_least(0), default=0)
    p.add_argument("--out", required=True, type=_nonempty, help="the log to write (.npz)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--plot", help="also draw the run (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from tslam import limits
    from tslam.robot import simulator
    from tslam.robot.array import load_array

    _refuse_existing_file(args.out, args.overwrite)
    _refuse_existing_file(args.plot, args.overwrite)
    limits.check_simulation(args.whisks, load_array(args.array).n_whiskers)

    path = simulator.simulate_to_file(
        arena=args.arena,
        array=args.array,
        behaviour=args.behaviour,
        n_whisks=args.whisks,
        seed=args.seed,
        out=args.out,
        plot=args.plot,
        progress=not args.quiet,
    )
    print(f"wrote {path}")
    return 0


def _add_stats(sub):
    p = sub.add_parser("stats", help="statistics of a whisker log")
    p.add_argument("log", help="a whisker log or a dataset name")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_stats)


def _cmd_stats(args) -> int:
    from tslam import datasets
    from tslam.robot import stats

    commands.prepare_logs([args.log], progress=True)
    with doing(f"reading {args.log}"):
        out = stats.log_statistics(datasets.load_whisker_log(args.log))
    if args.json:
        _print_json(out)
    else:
        print(stats.format_statistics(out))
    return 0


# ---------------------------------------------------------------- convert
def _add_convert(sub):
    p = sub.add_parser("convert", help="write a whisker log (.npz) as a ROS bag")
    p.add_argument("log", help="a whisker log (.npz) or a simulated dataset name")
    p.add_argument("--out", required=True, help="X.bag: a ROS 1 bag; else a ROS 2 bag folder")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3", help="ROS 2 only")
    p.set_defaults(func=_cmd_convert)


def _cmd_convert(args) -> int:
    from tslam import datasets
    from tslam.logs import rosbag

    path = rosbag.write_whisker_bag(
        datasets.load_whisker_log(args.log), args.out, storage=args.storage
    )
    print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------- graph
def _add_graph(sub):
    p = sub.add_parser("graph", help="optimise a 2-D pose graph (g2o) with tslam's optimiser")
    p.add_argument("file", help="a g2o file (VERTEX_SE2 / EDGE_SE2)")
    p.add_argument(
        "--isotropic",
        action="store_true",
        help="weigh edges isotropically, as SE-Sync does (tau, kappa)",
    )
    p.add_argument("--robust", choices=["gnc", "none"], default="none")
    p.add_argument("--out", help="write the optimised poses (TUM, vertex id as time)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_graph)


def _cmd_graph(args) -> int:
    from tslam.graph_file import optimize_g2o_file

    _refuse_existing_file(args.out, args.overwrite)
    with doing(f"optimising {args.file}"):
        out = optimize_g2o_file(
            args.file, isotropic=args.isotropic, robust=args.robust, out=args.out
        )
    if args.json:
        _print_json(out)
    else:
        for key in sorted(out):
            print(f"{key:16s} {out[key]}")
    return 0


# ---------------------------------------------------------------- bench / table / plot / demo
def _add_bench(sub):
    p = sub.add_parser("bench", help="run a sweep of methods over a grid of settings")
    p.add_argument("spec", nargs="?", help="a sweep file (YAML) instead of the options below")
    p.add_argument("--log", action="append", help="log path or dataset name (repeatable)")
    p.add_argument("--methods", help="comma-separated methods")
    p.add_argument(
        "--grid",
        action="append",
        metavar="KEY=V1,V2",
        help="a grid axis: noise_level or a setting; a setting applies to the methods that have it",
    )
    p.add_argument(
        "--realisations",
        type=_at_least(1),
        default=None,
        help="runs per parameter point, each with its own seed (default: the sweep file's, else 1)",
    )
    p.add_argument(
        "--seed",
        type=_at_least(0),
        default=None,
        help="the sweep's base seed (default: the sweep file's, else 0)",
    )
    p.add_argument(
        "--max-steps", type=_at_least(1), default=None, help="use only the first N steps"
    )
    p.add_argument("--out", help="the sweep's folder (its store; resumable)")
    p.add_argument("--scheduler", help="a Dask scheduler address (tcp://host:port)")
    p.add_argument(
        "--workers",
        type=_at_least(1),
        default=None,
        help="local cluster workers (default: one per core)",
    )
    p.add_argument("--retry-failed", action="store_true", help="run failed runs again")
    p.add_argument(
        "--stale",
        choices=["error", "redo", "keep"],
        default="error",
        help="stored runs made by other code (tslam's, or an outside back-end's file): refuse "
        "to resume (default), run them again, or keep them",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--preset",
        help="a named bundle of settings (tslam list presets) under --grid and the sweep file's",
    )
    p.set_defaults(func=_cmd_bench)


def _quiet_dask(args) -> None:
    """Dask's scheduler and nannies log every connection at INFO; keep that for ``-v``."""
    import distributed  # noqa: F401  (importing it sets its loggers' levels)

    if not args.verbose:
        logging.getLogger("distributed").setLevel(logging.WARNING)


def parse_grid(items: list[str] | None) -> dict[str, list]:
    """``["n_particles=32,100", "noise_level=0.5"]`` -> ``{"n_particles": [32, 100], ...}``."""
    grid: dict[str, list] = {}
    for item in items or []:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise UsageError(f"--grid expects key=v1,v2,..., got {item!r}")
        if key in grid:
            raise UsageError(f"--grid {key!r} is given twice")
        grid[key] = [_literal(v.strip()) for v in values.split(",")]
    return grid


def spec_from_args(args):
    """The :class:`tslam.sweep.SweepSpec` of ``tslam bench``: a YAML file, or the options
    (which override the file's)."""
    from tslam import sweep

    if args.spec:
        data = sweep.load_spec_file(args.spec).model_dump()
        where = args.spec
    else:
        data = {}
        where = "tslam bench"
    if args.log:
        data["logs"] = list(args.log)
    if args.methods:
        data["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.grid:
        data["grid"] = parse_grid(args.grid)
    for name in ("realisations", "seed", "out", "max_steps", "preset"):
        value = getattr(args, name, None)
        if value is not None:
            data[name] = value
    for name, option in (("logs", "--log"), ("methods", "--methods"), ("out", "--out")):
        if not data.get(name):
            raise UsageError(f"{where}: {option} is required (or give a sweep file)")
    if args.spec and getattr(args, "out", None) is None:
        folder = Path(args.spec).resolve().parent
        if not Path(data["out"]).resolve().is_relative_to(folder):
            raise UsageError(
                f"{where}: its out: {data['out']} is outside the sweep file's folder; a sweep "
                "file writes only inside its own folder: give --out to write elsewhere"
            )
    return sweep.build_spec(data, where)


def _cmd_bench(args) -> int:
    from tslam import sweep

    _quiet_dask(args)
    spec = spec_from_args(args)
    commands.prepare_logs(spec.logs, progress=not args.quiet)
    with doing(f"running the sweep into {spec.out}"):
        summary = sweep.run_sweep(
            spec,
            scheduler=args.scheduler,
            n_workers=args.workers,
            progress=not args.quiet,
            retry_failed=args.retry_failed,
            stale=args.stale,
        )
    print(summary)
    if spec.summary and not summary.n_failed:
        with doing(f"summarising {spec.out} with {spec.summary}"):
            print(f"summary: {sweep.write_summary(spec.summary, spec.out)}")
    elif spec.summary:
        print("summary: not made (some runs failed; --retry-failed runs them again)")
    return 1 if summary.n_failed else 0


def _add_table(sub):
    p = sub.add_parser("table", help="a result table from a sweep folder")
    p.add_argument("dir")
    p.add_argument("--format", choices=["md", "latex", "csv"], default="md")
    p.add_argument("--by", help="comma-separated keys to group by")
    p.add_argument("--metrics", help="comma-separated metrics (default: omega, zeta_1800s, ...)")
    p.add_argument("--no-timing", action="store_true", help="leave out the timing rows")
    p.add_argument(
        "--long",
        action="store_true",
        help="one row per point and metric with min, median, mean and max (not one per point)",
    )
    p.add_argument(
        "--stat",
        choices=["min", "median", "mean", "max"],
        default="median",
        help="the statistic over realisations in the wide table's cells",
    )
    p.set_defaults(func=_cmd_table)


def _cmd_table(args) -> int:
    from tslam.report import tables

    by = args.by.split(",") if args.by else None
    metrics = args.metrics.split(",") if args.metrics else None
    with doing(f"reading {args.dir}"):
        if metrics:
            _check_table_metrics(args.dir, metrics)
        text = tables.sweep_table(
            args.dir,
            fmt=args.format,
            by=by,
            metrics=metrics,
            timing=not args.no_timing,
            form="long" if args.long else "wide",
            stat=args.stat,
        )
    print(text)
    return 0


def _check_table_metrics(folder, wanted: list[str]) -> None:
    """A metric asked for that no stored run has is a usage error, not an empty row."""
    from tslam import sweep

    known = {"ms_per_step", "smoothing_s"}
    for record in sweep.read_store(folder):
        result = record.get("result") or {}
        for part in ("metrics", "metrics_smoothed"):
            known.update(result.get(part) or {})
    unknown = [m for m in wanted if m not in known]
    if unknown and known - {"ms_per_step", "smoothing_s"}:
        raise UsageError(
            f"no run in {folder} has the metric {unknown[0]!r} "
            f"(they have: {', '.join(sorted(known))})"
        )


def _add_leaderboard(sub):
    p = sub.add_parser("leaderboard", help="a suite's leaderboard: per world and across worlds")
    p.add_argument("dir", help="a sweep folder (tslam bench SUITE.yaml --out DIR)")
    p.add_argument("--format", choices=["md", "latex", "csv"], default="md")
    p.add_argument("--out", help="write the tables to this file (else print them)")
    p.add_argument("--figure", help="write a figure of Omega per world to this PNG")
    p.add_argument("--no-timing", action="store_true", help="leave out time per whisk and memory")
    p.set_defaults(func=_cmd_leaderboard)


def _cmd_leaderboard(args) -> int:
    from tslam.report import leaderboard

    with doing(f"reading {args.dir}"):
        text = leaderboard.leaderboard_text(args.dir, args.format, timing=not args.no_timing)
        if args.figure:
            print(f"wrote {leaderboard.leaderboard_figure(args.dir, args.figure)}")
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def _add_plot(sub):
    p = sub.add_parser("plot", help="figures from a sweep folder or a run folder")
    p.add_argument("dir")
    p.add_argument("--out", help="folder for the figures (default DIR/figures)")
    p.set_defaults(func=_cmd_plot)


def _cmd_plot(args) -> int:
    from tslam.report import figures

    for path in figures.plot_folder(args.dir, out=args.out):
        print(f"wrote {path}")
    return 0


def _add_demo(sub):
    p = sub.add_parser("demo", help="the main job: benchmark the methods on the default log")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--whisks", type=_at_least(1), default=None, help="use only the first N whisks")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args) -> int:
    from tslam import demo

    _quiet_dask(args)
    report = demo.main_job(Path(args.out), n_whisks=args.whisks)
    print(report)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tslam", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"tslam {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (
        _add_run,
        _add_metrics,
        _add_simulate,
        _add_stats,
        _add_convert,
        _add_graph,
        _add_bench,
        _add_table,
        _add_plot,
        _add_leaderboard,
        _add_demo,
        commands.add_list,
        commands.add_settings,
        commands.add_animate,
        commands.add_view,
    ):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command; every error ends here as one line on stderr and an exit status (2: a
    usage error, 1: any other failure, 130: interrupted); ``--debug`` re-raises instead. Output
    cut short by a closed pipe (``tslam table ... | head``) ends quietly with status 141."""
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        if not (args.verbose or debug):
            # numpy's "mean of empty slice" and the like: the figure is NaN, and says so itself
            warnings.filterwarnings("ignore", category=RuntimeWarning, module="numpy")
        status = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
        return status
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except KeyboardInterrupt:
        print("tslam: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the one place any error becomes one line
        if debug:
            raise
        print(f"tslam: error: {describe(exc)}", file=sys.stderr)
        return 2 if isinstance(exc, UsageError) else 1


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush does not fail again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
