"""The installed package wins over a folder named tslam on sys.path (a clone beside a script)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import tslam

PACKAGE_INIT = Path(tslam.__file__).resolve()
SHOW = "import tslam; print(tslam.__file__); print(tslam.__version__)"


@pytest.fixture
def beside_a_clone(tmp_path) -> Path:
    """A folder holding a clone-like `tslam` folder (no __init__.py at its top) and a script."""
    clone = tmp_path / "tslam"
    (clone / "tslam").mkdir(parents=True)
    (clone / "README.md").write_text("another clone\n")
    (tmp_path / "script.py").write_text(SHOW + "\n")
    return tmp_path


def _python(args: list[str], cwd: Path, pythonpath: str | None = None):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    "how", ["script", "command", "pythonpath"], ids=["script", "python -c", "PYTHONPATH"]
)
def test_import_finds_the_package_not_the_clone(beside_a_clone, how):
    if how == "script":
        out = _python(["script.py"], beside_a_clone)
    elif how == "command":
        out = _python(["-c", SHOW], beside_a_clone)
    else:
        out = _python(["-c", SHOW], beside_a_clone / "tslam", pythonpath=str(beside_a_clone))
    assert out.returncode == 0, out.stderr
    path, version = out.stdout.split()
    assert Path(path).resolve() == PACKAGE_INIT
    assert version == tslam.__version__


def test_python_m_runs_the_cli_beside_a_clone(beside_a_clone):
    out = _python(["-m", "tslam.cli", "--version"], beside_a_clone)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"tslam {tslam.__version__}"
