"""Seeded fuzzing of every input format tslam reads (issue 23): a few hundred mutations of a
valid file per format, each fed to the library's reader in-process. A case passes if the
reader returns finite data or raises :class:`tslam.errors.TslamError`; it fails on any other
exception, on a case that runs longer than its time limit (a hang), and on NaN or infinity in
what the reader returned (garbage accepted silently)."""

import bz2
import io
import json
import math
import os
import random
import signal
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tslam.errors import TslamError

REPO = Path(__file__).resolve().parents[1]
N_CASES = int(os.environ.get("TSLAM_FUZZ_CASES", 250))  # per format; more for a deeper look
SEED_BASE = int(os.environ.get("TSLAM_FUZZ_SEED", 0))  # another seed: other mutations
CASE_LIMIT_S = 2.0

#: Values that readers get wrong: not numbers, not finite, too large, the wrong type, not ASCII.
ODD_TOKENS = [
    b"nan", b"inf", b"-inf", b"1e308", b"1e200", b"-1e155", b"1e-320", b"100000000000000000000000",
    b"-1", b"0", b"-0", b"true", b"null", b"[]", b"{}", b'""', b"\xd9\xa0", b"\xff", b"\x00",
    b"1.2.3", b"0x10", b"1_000", b"\xef\xbb\xbf", b"*a", b"&a", b"9" * 400,
]  # fmt: skip


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One to three random edits: replace a token by an odd one, flip or insert a byte, delete
    or duplicate a stretch or a line, swap two lines, truncate."""
    for _ in range(rng.randint(1, 3)):
        kind = rng.randrange(8)
        if not data:
            data = rng.choice(ODD_TOKENS)
            continue
        at = rng.randrange(len(data))
        if kind <= 2:  # a token (white space or JSON/YAML punctuation delimited) replaced
            tokens = [t for t in _token_spans(data)]
            if tokens:
                start, end = rng.choice(tokens)
                data = data[:start] + rng.choice(ODD_TOKENS) + data[end:]
        elif kind == 3:
            data = data[:at] + bytes([rng.randrange(256)]) + data[at + 1 :]
        elif kind == 4:
            data = data[:at] + rng.choice(ODD_TOKENS + [b"\n", b" ", b","]) + data[at:]
        elif kind == 5:
            data = data[:at] + data[at + rng.randint(1, 64) :]
        elif kind == 6:
            lines = data.split(b"\n")
            i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
            if rng.random() < 0.5:
                lines.insert(i, lines[j])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        else:
            data = data[:at]
    return data


def _token_spans(data: bytes) -> list[tuple[int, int]]:
    spans, start = [], None
    for i, byte in enumerate(data):
        delimiter = byte in b" \t\n\r,:[]{}"
        if start is None and not delimiter:
            start = i
        elif start is not None and delimiter:
            spans.append((start, i))
            start = None
    if start is not None:
        spans.append((start, len(data)))
    return spans


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang(f"longer than {CASE_LIMIT_S} s")


def fuzz(
    name: str, base: bytes, read, check, tmp_path: Path, suffix: str, seed: int, n_cases=N_CASES
) -> None:
    """``n_cases`` mutations of ``base`` written to a file and given to ``read(path)``; the
    result goes to ``check`` (which asserts it holds no NaN where none may be)."""
    rng = random.Random(SEED_BASE * 1000 + seed)
    failures = []
    previous = signal.signal(signal.SIGALRM, _alarm)
    try:
        for case in range(n_cases):
            data = mutate(base, rng)
            path = tmp_path / f"case{suffix}"
            path.write_bytes(data)
            signal.setitimer(signal.ITIMER_REAL, CASE_LIMIT_S)
            try:
                check(read(path))
            except TslamError:
                pass
            except Exception as exc:  # noqa: BLE001 (any other exception is the finding)
                failures.append((case, f"{type(exc).__name__}: {exc}"[:300], data[:200]))
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert not failures, f"{name}: {len(failures)} of {n_cases} cases failed; first: {failures[:3]}"


def finite(*arrays):
    for a in arrays:
        a = np.asarray(a, dtype=float)
        assert np.all(np.isfinite(a)), "NaN or infinity accepted"


# ---------------------------------------------------------------- the formats
@pytest.fixture(scope="module")
def carmen_base() -> bytes:
    lines = bz2.decompress((REPO / "datasets" / "intel.clf.bz2").read_bytes()).split(b"\n")
    return b"\n".join(lines[:60]) + b"\n"


def _check_carmen(log):
    finite(log.t, log.odom_pose, log.laser_pose, log.angle_min, log.angle_increment)
    finite(log.max_range, log.odom.pose, log.odom.t)
    beams = np.arange(log.ranges.shape[1])[None, :] < log.n_beams[:, None]
    finite(log.ranges[beams])


@pytest.mark.parametrize("compressed", [False, True], ids=["plain", "bz2"])
def test_fuzz_carmen(tmp_path, carmen_base, compressed):
    from tslam.logs.carmen import read_carmen

    if compressed:

        def read(path):
            path.write_bytes(bz2.compress(path.read_bytes(), compresslevel=1))
            return read_carmen(path)

    else:
        read = read_carmen
    fuzz("carmen", carmen_base, read, _check_carmen, tmp_path, ".clf", seed=1 + compressed)


def test_fuzz_relations(tmp_path):
    from tslam.logs.relations import read_relations

    base = b"\n".join((REPO / "datasets" / "intel.relations").read_bytes().split(b"\n")[:30])

    def check(rel):
        finite(rel.t1, rel.t2, rel.delta)

    fuzz("relations", base, read_relations, check, tmp_path, ".relations", seed=3)


def test_fuzz_tum(tmp_path):
    from tslam.logs.tum import read_tum, write_tum

    t = np.arange(20) * 0.5
    poses = np.c_[np.cos(t), np.sin(t), t]
    base = write_tum(tmp_path / "base.tum", t, poses, header="fuzz").read_bytes()
    fuzz("tum", base, read_tum, lambda out: finite(*out), tmp_path, ".tum", seed=4)


def _g2o_base() -> bytes:
    lines = [f"VERTEX_SE2 {i} {i}.0 0.5 0.1" for i in range(8)]
    lines += [f"EDGE_SE2 {i} {i + 1} 1.0 0.0 0.05 500 0 0 500 0 2000" for i in range(7)]
    lines += ["EDGE_SE2 0 7 7.0 0.2 0.3 100 0 0 100 0 400", "FIX 0"]
    return ("\n".join(lines) + "\n").encode()


def _check_g2o(graph):
    finite(graph.measurements, graph.information, graph.ids)
    rows_ok = np.all(np.isfinite(graph.poses), axis=1) | np.all(np.isnan(graph.poses), axis=1)
    assert rows_ok.all(), "a vertex pose half NaN"


@pytest.mark.parametrize("suffix", [".g2o", ".g2o.bz2"])
def test_fuzz_g2o(tmp_path, suffix):
    from tslam.logs.g2o import read_g2o

    def read(path):
        if suffix.endswith(".bz2"):
            path.write_bytes(bz2.compress(path.read_bytes(), compresslevel=1))
        return read_g2o(path)

    fuzz("g2o", _g2o_base(), read, _check_g2o, tmp_path, suffix, seed=5 + len(suffix))


@pytest.fixture(scope="module")
def whisker_members(tmp_path_factory):
    from tslam.robot.simulator import simulate_to_file

    path = simulate_to_file(n_whisks=8, seed=2, out=tmp_path_factory.mktemp("w") / "w.npz")
    with zipfile.ZipFile(path) as zf:
        return {name: zf.read(name) for name in zf.namelist()}


def test_fuzz_whisker_log(tmp_path, whisker_members):
    """Mutations of one member at a time (the meta document, an array's header or its data),
    packed into a valid archive so that the reader gets past the CRC check; and of the
    archive's raw bytes."""
    from tslam.logs import whisker

    names = sorted(whisker_members)
    base = json.dumps(names).encode()  # a stand-in: `read` mutates the members itself
    rng = random.Random(SEED_BASE * 1000 + 60)

    def read(path):
        member = rng.choice(names)
        data = whisker_members[member]
        if member != "meta.npy" and rng.random() < 0.7:
            cut = data.index(b"\n") + 1  # the header's end: mutate the header mostly
            data = mutate(data[:cut], rng) + data[cut:]
        else:
            data = mutate(data, rng)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as zf:
            for name in names:
                zf.writestr(name, data if name == member else whisker_members[name])
        raw = buffer.getvalue()
        path.write_bytes(mutate(raw, rng) if rng.random() < 0.1 else raw)
        return whisker.load(path)

    def check(log):
        finite(log.t, log.odom_raw, log.sweep_tips, log.deflection)
        finite(log.contact_est[log.contact])

    fuzz("whisker log", base, read, check, tmp_path, ".npz", seed=6)


def _check_arena(arena):
    for shape in (arena.wall, *arena.obstacles):
        finite(getattr(shape, "vertices", getattr(shape, "center", 0.0)))
        finite(getattr(shape, "radius", 0.0))
    if arena.start is not None:
        finite(arena.start)


def test_fuzz_arena_json(tmp_path):
    from tslam.robot.arena import load_arena

    base = (REPO / "tslam" / "data" / "arenas" / "cluttered-arena.json").read_bytes()
    fuzz("arena", base, load_arena, _check_arena, tmp_path, ".json", seed=7)


def test_fuzz_array_json(tmp_path):
    from tslam.robot.array import load_array

    def check(array):
        finite(array.base, array.rest_yaw, array.elevation, array.length, array.sweep)

    base = (REPO / "tslam" / "data" / "arrays" / "shrewbot.json").read_bytes()
    fuzz("array", base, load_array, check, tmp_path, ".json", seed=8)


def test_fuzz_sweep_yaml(tmp_path):
    from tslam import sweep

    base = (
        b"# a sweep\nlogs: [shrewbot-arena, intel]\nmethods: [dead-reckoning, pf]\n"
        b"grid:\n  n_particles: [10, 30]\n  noise_level: [0.5, 1.0]\n"
        b"settings:\n  pf: {p_prior: 0.1, extent_m: 4.0}\nrealisations: 3\nseed: 7\nout: o\n"
    )

    def read(path):
        return sweep.expand(sweep.load_spec_file(path), check_logs=False)

    def check(tasks):
        for task in tasks:
            values = [task.noise_level or 0.0, *task.settings.values()]
            finite(*[v for v in values if isinstance(v, float)])

    fuzz("sweep", base, read, check, tmp_path, ".yaml", seed=9)


def test_the_mutator_is_seeded_and_changes_the_input():
    base = _g2o_base()
    first = [mutate(base, random.Random(0)) for _ in range(3)]
    assert first == [mutate(base, random.Random(0)) for _ in range(3)]
    assert sum(mutate(base, random.Random(k)) != base for k in range(50)) >= 45


def test_a_hang_is_caught(tmp_path):
    def slow(path):
        deadline = time.monotonic() + 10 * CASE_LIMIT_S
        while time.monotonic() < deadline:
            math.sqrt(2.0)

    with pytest.raises(AssertionError, match="Hang"):
        fuzz("slow", b"x", slow, lambda out: None, tmp_path, ".x", seed=0, n_cases=1)


def test_fuzz_the_graph_command(tmp_path, capsys):
    """Mutated g2o files through ``tslam graph`` in-process, optimisation included: exit 0 with
    strict JSON and a finite cost, or one line that is not a foreign exception's name."""
    import re

    from tslam import cli

    rng = random.Random(SEED_BASE * 1000 + 10)
    raw = re.compile(r"\b[A-Z]\w*(Error|Exception)\b: ")
    failures = []
    path = tmp_path / "case.g2o"
    for case in range(N_CASES // 2):
        path.write_bytes(mutate(_g2o_base(), rng))
        robust = ["--robust", "gnc"] if case % 2 else []
        status = cli.main(["graph", str(path), "--json", *robust])
        out, err = capsys.readouterr()
        lines = [line for line in err.splitlines() if not line.startswith("WARNING")]
        if status == 0:
            cost = json.loads(out, parse_constant=lambda c: math.nan)["cost"]
            ok = cost is not None and math.isfinite(cost) and not lines
        else:
            ok = status in (1, 2) and len(lines) == 1 and not raw.search(lines[0])
        if not ok:
            failures.append((case, status, lines[:2], path.read_bytes()[:120]))
    assert not failures, failures[:3]
