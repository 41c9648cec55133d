"""Named datasets: simulated whisker logs regenerated from their seed and cached, and the real
logs shipped in the repository's ``datasets/`` folder.

A name is resolved before a path: ``shrewbot-arena`` is the default simulated log (made on first
use, then read from the cache folder ``$TSLAM_CACHE``, default ``~/.cache/tslam``); ``intel`` is
the Intel Research Lab CARMEN log. Anything else is taken as a path; a log's reference
relations are found beside it by name (``intel.relations`` beside ``intel.clf.bz2``, and
``run.relations`` beside a ROS bag ``run.bag`` or a ROS 2 bag folder ``run``).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

from tslam.errors import TslamError, UsageError

log = logging.getLogger(__name__)

REPO_DATASETS = Path(__file__).resolve().parents[1] / "datasets"

#: Simulated datasets: name -> the simulator's arguments. The seed is part of the name's meaning.
SIMULATED = {
    "shrewbot-arena": dict(
        arena="shrewbot-arena", array="shrewbot", behaviour="attention", n_whisks=2857, seed=2013
    ),
    "square-arena": dict(
        arena="square-arena", array="shrewbot", behaviour="attention", n_whisks=2857, seed=2013
    ),
    "cluttered-arena": dict(
        arena="cluttered-arena", array="shrewbot", behaviour="attention", n_whisks=2857, seed=2013
    ),
    # Wall following starts beside the wall, facing along it with the wall on the left: from
    # the arena's centre the follower met the small cylinder first and circled it for the whole
    # run (seed 2013: 6 % of the arena visited).
    "shrewbot-arena-wall": dict(
        arena="shrewbot-arena",
        array="shrewbot",
        behaviour="wall-following",
        n_whisks=2857,
        seed=2013,
        start=(1.38, 0.0, -math.pi / 2),
    ),
}

#: Real logs shipped in datasets/: name -> (log file, relations file or None).
REAL = {
    "intel": ("intel.clf.bz2", "intel.relations"),
    "mit-csail": ("mit-csail.clf.bz2", None),
    "fr-clinic": ("fr-clinic_robotlaser.clf.bz2", None),
}


def cache_dir() -> Path:
    return Path(os.environ.get("TSLAM_CACHE", Path.home() / ".cache" / "tslam"))


def recipe(name: str) -> dict | None:
    """The simulator's arguments for a simulated dataset name, or None if it is not one.

    ``NAME@SEED`` (``shrewbot-arena@2014``) is ``NAME``'s recipe with the simulator seed
    ``SEED``: another realisation of the same setting (trajectory, sensor and odometry noise).
    ``sim:WORLD:BEHAVIOUR:WHISKS[@SEED]`` is a benchmark world's log (:func:`world_recipe`).
    ``...~odometry:EPS:SEED`` is that log with its raw odometry perturbed
    (:func:`odometry_perturbation`); the recipe then holds ``odometry_perturbation``.
    """
    name, perturbation = _split_perturbation(name)
    args = _simulator_recipe(name)
    if args is None or perturbation is None:
        return args
    return {**args, "odometry_perturbation": perturbation}


#: The name suffix of a simulated log whose raw odometry is perturbed (:func:`odometry_perturbation`).
PERTURBATION_MARK = "~odometry:"


def _split_perturbation(name: str) -> tuple[str, dict | None]:
    """``NAME~odometry:EPS:SEED`` -> ``(NAME, {"eps": EPS, "seed": SEED})``; else ``(name, None)``."""
    base, sep, rest = name.partition(PERTURBATION_MARK)
    if not sep:
        return name, None
    eps, _, seed = rest.partition(":")
    try:
        value = float(eps)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0 and seed.isdigit()):
        raise UsageError(
            f"dataset {name!r}: a perturbed log is NAME{PERTURBATION_MARK}EPS:SEED "
            "(EPS a relative size >= 0, SEED digits)"
        )
    return base, {"eps": value, "seed": int(seed)}


def odometry_perturbation(log, eps: float, seed: int):
    """``log`` with its raw odometry scaled by ``1 + eps z``, ``z`` standard normal per channel
    and whisk from ``numpy.random.default_rng(seed)``: a change far below any physical meaning
    (``eps = 1e-9``: picometres on centimetre steps) that shows how much a result owes to chance
    (``benchmarks/sweeps/graph_sensitivity.yaml``). ``seed`` 0 is the log as it is."""
    import dataclasses

    import numpy as np

    if seed == 0:
        return log
    z = np.random.default_rng(seed).standard_normal(log.odom_raw.shape)
    return dataclasses.replace(log, odom_raw=log.odom_raw * (1.0 + eps * z))


def _simulator_recipe(name: str) -> dict | None:
    base, sep, seed = name.partition("@")
    if base.startswith("sim:"):
        args = world_recipe(base)
    elif base in SIMULATED:
        args = SIMULATED[base]
    else:
        return None
    if not sep:
        return dict(args)
    if not seed.isdigit():
        raise UsageError(f"dataset {name!r}: the part after '@' must be a simulator seed (digits)")
    return {**args, "seed": int(seed)}


def world_recipe(base: str) -> dict:
    """The recipe of ``sim:WORLD:BEHAVIOUR:WHISKS`` (a benchmark suite's log): the shrewbot
    array in the packaged arena or map ``WORLD``, from the world's start, seed 0 (``@SEED``
    sets it)."""
    parts = base.split(":")
    if len(parts) != 4 or not parts[3].isdigit() or int(parts[3]) < 1:
        raise UsageError(f"dataset {base!r}: a world's log is sim:WORLD:BEHAVIOUR:WHISKS")
    _, world, behaviour, whisks = parts
    return dict(arena=world, array="shrewbot", behaviour=behaviour, n_whisks=int(whisks), seed=0)


def is_simulated(name: str) -> bool:
    """Whether ``name`` names a simulated dataset (``NAME``, ``NAME@SEED``, either with
    ``~odometry:EPS:SEED``)."""
    try:
        return recipe(str(name)) is not None
    except UsageError:
        return False


def recipe_hash(name: str) -> str:
    """A digest of what makes a simulated dataset: its arguments and the simulator itself.

    It hashes the arguments, the simulator's source files (``tslam/robot/*.py``) and the packaged
    arenas and arrays, so a changed simulator never reads a stale cached log.
    """
    import hashlib
    import json

    package = Path(__file__).resolve().parent
    digest = hashlib.sha256(json.dumps(recipe(name), sort_keys=True).encode())
    files = sorted((package / "robot").glob("*.py"))
    files += sorted((package / "data" / "arenas").glob("*.json"))
    files += sorted((package / "data" / "arrays").glob("*.json"))
    for f in files:
        digest.update(f.relative_to(package).as_posix().encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:12]


def simulated_path(name: str, progress: bool = False) -> Path:
    """The cached file of a simulated dataset, made on first use (written atomically, so
    concurrent processes, such as a sweep's workers, never read a half-written log);
    ``progress`` shows the simulator's progress bar when it has to be made."""
    from tslam.robot import simulator

    args = recipe(name)
    if args is None:
        raise UsageError(f"no simulated dataset {name!r} (simulated: {', '.join(SIMULATED)})")
    perturbation = args.pop("odometry_perturbation", None)
    if perturbation is not None:
        return _perturbed_path(name, perturbation, progress)
    base = name.partition("@")[0]
    path = cache_dir() / f"{base}-seed{args['seed']}-n{args['n_whisks']}-{recipe_hash(name)}.npz"
    if not path.exists():
        log.info("simulating %s into %s", name, path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        try:
            simulator.simulate_to_file(**args, out=tmp, progress=progress)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


def _perturbed_path(name: str, perturbation: dict, progress: bool) -> Path:
    """The cached perturbed copy of a simulated log (:func:`odometry_perturbation`), made from
    the unperturbed log's file on first use, atomically."""
    from tslam.logs import whisker

    source = simulated_path(_split_perturbation(name)[0], progress)
    if perturbation["seed"] == 0:
        return source  # seed 0 is the log as it is
    path = source.with_name(
        f"{source.stem}-odometry-{perturbation['seed']}-{recipe_hash(name)}.npz"
    )
    if not path.exists():
        log.info("perturbing the odometry of %s into %s", source, path)
        copy = odometry_perturbation(whisker.load(source), **perturbation)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        try:
            whisker.save(copy, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


def resolve(name_or_path: str | Path, progress: bool = False) -> tuple[Path, Path | None]:
    """``(log path, relations path or None)`` for a dataset name or a path; ``progress`` as
    in :func:`simulated_path`."""
    key = str(name_or_path)
    if not key.strip():
        raise UsageError("an empty log name: give a log path or a dataset name")
    if recipe(key) is not None:
        return simulated_path(key, progress), None
    if key in REAL:
        log_file, rel_file = REAL[key]
        return REPO_DATASETS / log_file, None if rel_file is None else REPO_DATASETS / rel_file
    path = Path(name_or_path)
    if not path.exists():
        names = ", ".join(list(SIMULATED) + list(REAL))
        raise UsageError(
            f"no such log or dataset: {key!r} (datasets: {names}; a simulated one takes @SEED)"
        )
    return path, sibling_relations(path)


def sibling_relations(path: Path) -> Path | None:
    """``intel.relations`` beside ``intel.clf.bz2``, if it exists: the name without its
    compression suffix and then its format's suffix, whatever the sensor (``run.bag``, a ROS 2
    bag folder ``run``)."""
    base = path.name
    for suffix in (".gz", ".bz2", ".xz"):
        base = base.removesuffix(suffix)
    base = Path(base).stem
    candidate = path.with_name(base + ".relations")
    return candidate if candidate.exists() and candidate != path else None


def is_whisker_log(path: Path) -> bool:
    return path.suffix == ".npz"


def is_rosbag(path: Path) -> bool:
    """A ROS 1 ``.bag``, a ROS 2 ``.db3`` or ``.mcap`` file, or a ROS 2 bag folder."""
    from tslam.logs import rosbag

    return rosbag.is_rosbag(path)


def load_whisker_log(name_or_path: str | Path):
    from tslam.logs import whisker

    path, _ = resolve(name_or_path)
    if not is_whisker_log(path):
        raise TslamError(f"{path} is not a whisker log (.npz)")
    return whisker.load(path)
