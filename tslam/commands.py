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

    if args.json:
        print(json.dumps(catalog.listing(args.what), indent=2, default=str))
    else:
        print(catalog.format_listing(args.what))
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

    if args.json:
        print(json.dumps(catalog.settings(args.method), indent=2, default=str))
    else:
        print(catalog.format_settings(args.method))
    return 0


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
