"""The set-up's warm-up reaches every numba kernel, so that no run compiles one."""

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import tslam
from tslam import warm_up


def _kernels():
    for info in pkgutil.walk_packages(tslam.__path__, "tslam."):
        if info.name.startswith(("tslam.viewer", "tslam.report")):
            continue
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == info.name:
                yield f"{info.name}.{name}", value


def test_warm_up_compiles_every_kernel_that_is_not_inlined():
    """Inlined kernels, and kernels called only by other kernels, are compiled into their
    callers; every other one must have been compiled by the warm-up's runs (a new kernel the
    runs do not reach fails here)."""
    lines = warm_up.warm_up()
    assert len(lines) == len(warm_up.RUNS)
    kernels = dict(_kernels())
    assert len(kernels) >= 10  # the grid, matching, scan odometry and clearance kernels
    called_by_kernels = {
        f"{kernel.__module__}.{callee}"
        for kernel in kernels.values()
        for callee in kernel.py_func.__code__.co_names
    }
    missed = [
        name
        for name, kernel in kernels.items()
        if kernel.targetoptions.get("inline") != "always"
        and name not in called_by_kernels
        and not kernel.signatures
    ]
    assert missed == []
