"""The ``tslam`` subcommands that answer questions without a run (``list``, ``settings``), the help
layout that shows every option's default, and the first-use simulation's progress.

Kept apart from :mod:`tslam.cli`, which registers them; the answers come from
:mod:`tslam.catalog`.
"""

from __future__ import annotations

import argparse
import json

#: Words in an option's help that already say its default.
_SAYS_DEFAULT = ("default", "%(default)")


def default_text(action: argparse.Action) -> str:
    """``(default: 0)``, ``(default: off)`` for a flag, ``(default: not set)`` where nothing is
    set, ``(required)``; empty for positionals and where there is no default to show."""
    if action.default is argparse.SUPPRESS or not action.option_strings:
        return ""
    if action.required:
        return "(required)"
    if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
        return f"(default: {'on' if action.default else 'off'})"
    if action.default is None or action.default == []:
        return "(default: not set)"
    return "(default: %(default)s)"


class DefaultsFormatter(argparse.HelpFormatter):
    """Help that ends every option's line with its default (:func:`default_text`), left alone
    where the help text already says it."""

    def _get_help_string(self, action):
        text = (action.help or "").strip()
        if any(word in text.lower() for word in _SAYS_DEFAULT) or "(required)" in text:
            return text
        return f"{text} {default_text(action)}".strip()


def show_default(action: argparse.Action) -> argparse.Action:
    """Give an option without help text one that says its default, so it is listed too."""
    if action.help is None and action.option_strings:
        action.help = default_text(action) or None
    return action


# ---------------------------------------------------------------- list / settings
def add_list(sub) -> None:
    from tslam.catalog import KINDS

    p = sub.add_parser(
        "list",
        help="list what tslam ships: datasets, methods, presets, arenas or arrays",
        description="What tslam ships. Simulated datasets are made on first use and cached in "
        "~/.cache/tslam (TSLAM_CACHE moves it).",
    )
    p.add_argument("what", choices=KINDS, help="what to list")
    p.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    p.set_defaults(func=_cmd_list)


def _cmd_list(args) -> int:
    from tslam import catalog

    return _print(args.json, catalog.listing, catalog.format_listing, args.what)


def _print(as_json: bool, rows, table, what) -> int:
    """Print ``rows(what)`` as JSON or ``table(what)`` as text."""
    print(json.dumps(rows(what), indent=2, default=str) if as_json else table(what))
    return 0


def add_settings(sub) -> None:
    p = sub.add_parser(
        "settings",
        help="every setting of a method: its type, default, bounds and meaning",
        description="Every setting of a method, from the pydantic model its back-end validates "
        "with. Set one with tslam run --set NAME=VALUE, or a bundle with --preset NAME.",
    )
    p.add_argument("method", help="pf, graph, dead-reckoning or package.module:Class")
    p.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    p.set_defaults(func=_cmd_settings)


def _cmd_settings(args) -> int:
    from tslam import catalog

    return _print(args.json, catalog.settings, catalog.format_settings, args.method)


def prepare_logs(logs, progress: bool) -> None:
    """Simulate the named simulated datasets that are not cached yet, with a progress bar
    (a first use takes 10-30 s); paths and cached datasets are left as they are."""
    from tslam import datasets

    for name in logs or []:
        if isinstance(name, str) and datasets.is_simulated(name):
            datasets.simulated_path(name, progress=progress)


# ---------------------------------------------------------------- animate
def add_animate(sub) -> None:
    p = sub.add_parser(
        "animate",
        help="an animation of a saved run (GIF, or MP4 with ffmpeg), step by step",
        description="Each frame one step of the run: the true, estimated and input paths so "
        "far, the contacts of that step and every contact so far at the estimated pose.",
    )
    p.add_argument("dir", help="a run folder (tslam run --out)")
    p.add_argument("--out", required=True, help="the animation to write (.gif or .mp4)")
    p.add_argument("--frames", type=int, default=200, help="at most this many frames")
    p.add_argument("--fps", type=int, default=15, help="frames per second")
    p.add_argument(
        "--no-contacts", action="store_true", help="do not read the log again for its contacts"
    )
    p.set_defaults(func=_cmd_animate)


def _cmd_animate(args) -> int:
    from tslam.errors import UsageError
    from tslam.report import animation

    if args.frames < 1 or args.fps < 1:
        raise UsageError("--frames and --fps must be at least 1")
    path = animation.animate(
        args.dir, args.out, max_frames=args.frames, fps=args.fps, with_contacts=not args.no_contacts
    )
    print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------- metrics: APE / RPE
def add_pose_error_options(p) -> None:
    """``tslam metrics``' evo-style options: APE and RPE of --est against --ref."""
    from tslam import pose_errors

    g = p.add_argument_group("APE and RPE against --ref (evo's statistics, planar)")
    g.add_argument("--ape", action="store_true", help="absolute pose error")
    g.add_argument("--rpe", action="store_true", help="relative pose error")
    g.add_argument(
        "--align",
        choices=pose_errors.ALIGNMENTS,
        default="se2",
        help="APE: align the estimate by a rotation and a translation (never a reflection), "
        "with a scale too, or not at all",
    )
    g.add_argument(
        "--relation",
        choices=pose_errors.RELATIONS,
        default="translation",
        help="the error's translation norm (m) or its angle (rad)",
    )
    g.add_argument("--delta", type=float, default=1.0, help="RPE: the pairs' distance apart")
    g.add_argument(
        "--delta-unit",
        choices=pose_errors.DELTA_UNITS,
        default="frames",
        help="RPE: delta in frames or in metres travelled",
    )
    g.add_argument("--all-pairs", action="store_true", help="RPE: a pair from every pose")
    g.add_argument(
        "--max-dt", type=float, default=0.01, help="largest time difference of associated poses, s"
    )
    g.add_argument("--plot", help="draw the errors along the trajectory into this PNG")


def pose_error_report(args, est, ref) -> dict:
    """``ape_<statistic>``, ``rpe_<statistic>`` (evo's names) and their counts for --ape and
    --rpe; ``{}`` when neither is asked. ``est`` and ``ref`` are ``(t, poses)``."""
    from tslam import pose_errors
    from tslam.errors import UsageError

    if not (args.ape or args.rpe or args.plot):
        return {}
    if ref is None:
        raise UsageError("--ape, --rpe and --plot need --ref")
    ref_poses, est_poses, t = pose_errors.associate(*ref, *est, max_dt=args.max_dt)
    out: dict = {}
    ape_errors = rpe_errors = pairs = None
    if args.ape or args.plot:
        ape_errors = pose_errors.ape(ref_poses, est_poses, args.align, args.relation)
        out.update({f"ape_{k}": v for k, v in pose_errors.statistics(ape_errors).items()})
        out.update(ape_n=int(ape_errors.size), ape_alignment=args.align)
    if args.rpe or args.plot:
        rpe_errors, pairs = pose_errors.rpe(
            ref_poses, est_poses, args.delta, args.delta_unit, args.all_pairs, args.relation
        )
        out.update({f"rpe_{k}": v for k, v in pose_errors.statistics(rpe_errors).items()})
        out["rpe_n"] = int(rpe_errors.size)
    if args.plot:
        from tslam.report import figures

        moved = pose_errors.align(ref_poses, est_poses, args.align)
        fig = figures.figure_pose_errors(
            t, ref_poses, moved, ape_errors, t[pairs[:, 1]], rpe_errors, args.relation
        )
        fig.savefig(args.plot, dpi=110)
        out["plot"] = args.plot
    if not args.ape:
        out = {k: v for k, v in out.items() if not k.startswith("ape_")}
    if not args.rpe:
        out = {k: v for k, v in out.items() if not k.startswith("rpe_")}
    return out


# ---------------------------------------------------------------- view
def add_view(sub) -> None:
    p = sub.add_parser(
        "view",
        help="a recording of a saved run for the rerun viewer (needs the view extra)",
        description="Writes an .rrd recording, step by step: the true, estimated and input "
        "poses and paths, the contacts, the map; open it with `rerun FILE.rrd`. Needs "
        "rerun-sdk: pip install 'tslam[view]'.",
    )
    p.add_argument("dir", help="a run folder (tslam run --out)")
    p.add_argument("--out", help="the recording to write (default DIR/run.rrd)")
    p.add_argument(
        "--no-contacts", action="store_true", help="do not read the log again for its contacts"
    )
    p.set_defaults(func=_cmd_view)


def _cmd_view(args) -> int:
    from tslam.report import viewer

    path = viewer.record(args.dir, args.out, with_contacts=not args.no_contacts)
    print(f"wrote {path} (open it with: rerun {path})")
    return 0
