"""run.sh's set-up checks, run from bash with fake system tools on PATH."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
from pathlib import Path

import pytest

RUN_SH = Path(__file__).resolve().parents[1] / "run.sh"
N_TRIES = 100


def _bash(script: str, fake_bin: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if fake_bin is not None:
        env["PATH"] = f"{fake_bin}{os.pathsep}{env['PATH']}"
    return subprocess.run(
        ["bash", "-c", f"source {RUN_SH}\n{script}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _tool(folder: Path, name: str, body: str) -> None:
    path = folder / name
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(0o755)


@pytest.fixture
def big_cache(tmp_path) -> Path:
    """A fake ldconfig whose cache is far larger than a pipe and names libusb in its first line,
    so a reader that stops at the first match makes the writer die of SIGPIPE."""
    listing = tmp_path / "cache.txt"
    filler = "".join(
        f"\tlibfiller{i}.so.1 (libc6,x86-64) => /lib/libfiller{i}.so.1\n" for i in range(2000)
    )
    listing.write_text(
        "\tlibusb-1.0.so.0 (libc6,x86-64) => /lib/x86_64-linux-gnu/libusb-1.0.so.0\n" + filler
    )
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir()
    _tool(fake_bin, "ldconfig", f'cat "{listing}"\n')
    return fake_bin


def _count_misses(check: str, fake_bin: Path | None) -> int:
    out = _bash(
        f"misses=0; for i in $(seq {N_TRIES}); do {check} || misses=$((misses + 1)); done; "
        "echo $misses",
        fake_bin,
    )
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


def test_the_fake_cache_provokes_the_pipefail_race(big_cache):
    # The old check, on the same fake: it misses, so the test below can tell the two apart.
    assert _count_misses("ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0", big_cache) > 0


def test_library_check_never_misses_a_present_library(big_cache):
    assert _count_misses("have_library libusb-1.0.so.0", big_cache) == 0


def test_library_check_reports_an_absent_library(big_cache):
    assert _count_misses("have_library libnothere-9.so.0", big_cache) == N_TRIES


@pytest.mark.skipif(ctypes.util.find_library("usb-1.0") is None, reason="no libusb here")
def test_library_check_finds_this_machines_libusb():
    assert _count_misses("have_library libusb-1.0.so.0", None) == 0


def _fake_apt(tmp_path: Path, *, have_libusb: bool, lock_failures: int = 0, other_error=False):
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir(exist_ok=True)
    calls = tmp_path / "apt-calls.txt"
    calls.write_text("")
    lib = "libusb-1.0.so.0" if have_libusb else "libother.so.1"
    _tool(fake_bin, "ldconfig", f'echo "\t{lib} (libc6,x86-64) => /lib/{lib}"\n')
    _tool(fake_bin, "sudo", 'exec "$@"\n')
    _tool(fake_bin, "sleep", "exit 0\n")
    counter = tmp_path / "updates-failed.txt"
    counter.write_text("0")
    error = (
        "E: Network is unreachable"
        if other_error
        else "E: Could not get lock /var/lib/apt/lists/lock"
    )
    _tool(
        fake_bin,
        "apt-get",
        f'echo "$*" >> "{calls}"\n'
        f'if [[ " $* " == *" update "* ]]; then\n'
        f'  n=$(cat "{counter}")\n'
        f'  if [ "$n" -lt {lock_failures} ]; then echo $((n + 1)) > "{counter}"; '
        f'echo "{error}" >&2; exit 100; fi\n'
        f"fi\n",
    )
    return fake_bin, calls


def test_setup_leaves_apt_alone_when_libusb_is_present(tmp_path):
    fake_bin, calls = _fake_apt(tmp_path, have_libusb=True)
    out = _bash("ensure_libusb", fake_bin)
    assert out.returncode == 0, out.stderr
    assert calls.read_text() == ""


def test_setup_installs_a_missing_libusb_waiting_for_the_locks(tmp_path):
    fake_bin, calls = _fake_apt(tmp_path, have_libusb=False)
    out = _bash("ensure_libusb", fake_bin)
    assert out.returncode == 0, out.stderr
    lines = calls.read_text().splitlines()
    assert lines == [
        "-o DPkg::Lock::Timeout=600 update -qq",
        "-o DPkg::Lock::Timeout=600 install -y -qq libusb-1.0-0",
    ]


def test_apt_update_retries_while_the_lists_lock_is_held(tmp_path):
    fake_bin, calls = _fake_apt(tmp_path, have_libusb=False, lock_failures=3)
    out = _bash("apt_update", fake_bin)
    assert out.returncode == 0, out.stderr
    assert len(calls.read_text().splitlines()) == 4
    assert out.stderr.count("waiting for another package manager") == 1


def test_apt_update_gives_up_at_once_on_another_error(tmp_path):
    fake_bin, calls = _fake_apt(tmp_path, have_libusb=False, lock_failures=5, other_error=True)
    out = _bash("apt_update", fake_bin)
    assert out.returncode != 0
    assert len(calls.read_text().splitlines()) == 1
    assert "Network is unreachable" in out.stderr
