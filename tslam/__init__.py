"""tslam: tactile SLAM with active whiskers (Pearson et al., ICRA 2013) and beyond.

The library's entry points, imported when first used (numpy, GTSAM and matplotlib load only
then)::

    import tslam

    log = tslam.load_whisker_log("shrewbot-arena")  # a dataset name or a path
    result = tslam.run_backend(log, "pf", preset="localisation-shaft", seed=0)
    scores = tslam.evaluate(result.t, result.poses, reference=(result.t, result.ground_truth))
    tslam.figure_run(result).savefig("run.png")

``run_backend`` is :func:`tslam.run.run` (the module ``tslam.run`` keeps its name).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

from tslam.errors import FormatError, TslamError

try:
    __version__ = version("tslam")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

#: name -> (module, attribute): what ``tslam.<name>`` gives, imported on first use.
ENTRY_POINTS = {
    "load_whisker_log": ("tslam.datasets", "load_whisker_log"),
    "simulate": ("tslam.robot.simulator", "simulate"),
    "run_backend": ("tslam.run", "run"),
    "RunResult": ("tslam.run", "RunResult"),
    "evaluate": ("tslam.metrics", "evaluate"),
    "metrics_table": ("tslam.report.tables", "metrics_table"),
    "sweep_table": ("tslam.report.tables", "sweep_table"),
    "figure_run": ("tslam.report.figures", "figure_run"),
    "load_preset": ("tslam.presets", "load"),
}

__all__ = ["FormatError", "TslamError", "__version__", *ENTRY_POINTS]


def __getattr__(name: str):
    if name in ENTRY_POINTS:
        module, attr = ENTRY_POINTS[name]
        value = getattr(import_module(module), attr)
        globals()[name] = value  # the next access is a plain attribute
        return value
    raise AttributeError(f"module 'tslam' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(ENTRY_POINTS))
