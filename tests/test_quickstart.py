"""The README's library quickstart runs as written; ``import tslam`` exposes its entry points."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import tslam

README = Path(__file__).resolve().parents[1] / "README.md"


def quickstart_code() -> str:
    text = README.read_text()
    section = text.split("## Library quickstart", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the quickstart has one Python block"
    return blocks[0]


def test_the_readme_quickstart_runs_and_its_scores_agree_with_the_run(tmp_path):
    code = quickstart_code()
    assert len(code.strip().splitlines()) <= 10
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "pf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the score of the estimate by evaluate() is the run's own online E (same numbers, 3 digits)
    table_e = re.search(r"\| E \(median abs\. error\) \[m\] \| ([0-9.]+) \|", out.stdout)
    printed = re.search(r"E = ([0-9.]+) m, Omega = ([0-9.]+)", out.stdout)
    assert table_e and printed, out.stdout
    assert abs(float(table_e.group(1)) - float(printed.group(1))) < 1e-3
    assert float(printed.group(2)) < 1  # the shaft model beats its input on the default log


def test_import_tslam_is_light_and_every_entry_point_resolves():
    probe = "import sys, tslam; print('numpy' in sys.modules, 'matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["False", "False"], out.stderr
    for name, (module, attr) in tslam.ENTRY_POINTS.items():
        assert getattr(tslam, name) is getattr(__import__(module, fromlist=[attr]), attr)
        assert name in dir(tslam)
    from tslam import run as run_module  # the submodule keeps its name beside the entry point

    assert tslam.run is run_module and tslam.run_backend is run_module.run


def test_an_unknown_attribute_is_an_attribute_error():
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        tslam.nope  # noqa: B018
