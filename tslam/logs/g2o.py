"""2-D pose graphs in the g2o text format: ``VERTEX_SE2``, ``EDGE_SE2`` and ``FIX`` lines.

One line per element, fields separated by white space::

    VERTEX_SE2 id x y theta
    EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33
    FIX id [id ...]

``EDGE_SE2`` is the pose of vertex ``j`` in the frame of vertex ``i`` (metres, radians), with the
upper triangle of its 3 x 3 information matrix (inverse covariance) in row-major order over
``(x, y, theta)``. Blank lines and lines starting with ``#`` are skipped. A file whose name ends
in ``.gz``, ``.bz2`` or ``.xz`` is read and written through gzip, bzip2 or xz. Files without
``VERTEX_SE2`` lines (SE-Sync's ``CSAIL.g2o``, ``manhattan.g2o``) are valid: their vertices are
the edges' end points, with no initial pose (``poses`` is NaN there).

Numbers are ASCII, finite and below 1e154 in magnitude (:data:`tslam.errors.MAX_MAGNITUDE`); the
text is UTF-8 (a bad byte is named by its line). A graph must be connected: a vertex that no edge
reaches, or a second component, cannot be placed by the optimiser and is refused by the reader.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam.errors import MAX_MAGNITUDE, FormatError, decode_utf8

__all__ = [
    "PoseGraphFile",
    "read_g2o",
    "write_g2o",
    "information_from_upper",
    "upper_from_information",
    "first_vertices",
    "with_false_loop_closures",
]

_IU = np.triu_indices(3)


@dataclass
class PoseGraphFile:
    """A 2-D pose graph as read from a g2o file.

    ``ids`` ``(N,)`` sorted vertex ids; ``poses`` ``(N, 3)`` their initial poses (NaN rows for
    vertices the file names only in edges); ``edges`` ``(E, 2)`` vertex ids ``(i, j)``;
    ``measurements`` ``(E, 3)`` the pose of ``j`` in the frame of ``i``; ``information``
    ``(E, 3, 3)`` symmetric; ``fixed`` vertex ids named on ``FIX`` lines.
    """

    ids: np.ndarray
    poses: np.ndarray
    edges: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    fixed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n_poses(self) -> int:
        return len(self.ids)

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @property
    def has_initial_poses(self) -> bool:
        return bool(np.all(np.isfinite(self.poses)))

    def index_of(self, vertex_ids) -> np.ndarray:
        """Row indices into ``ids``/``poses`` of the given vertex ids."""
        return np.searchsorted(self.ids, np.asarray(vertex_ids))


def information_from_upper(upper) -> np.ndarray:
    """``(..., 6)`` upper triangle ``I11 I12 I13 I22 I23 I33`` to symmetric ``(..., 3, 3)``."""
    upper = np.asarray(upper, dtype=float)
    info = np.zeros(upper.shape[:-1] + (3, 3))
    info[..., _IU[0], _IU[1]] = upper
    info[..., _IU[1], _IU[0]] = upper
    return info


def upper_from_information(info) -> np.ndarray:
    """Symmetric ``(..., 3, 3)`` to its upper triangle ``(..., 6)``, row-major."""
    return np.asarray(info, dtype=float)[..., _IU[0], _IU[1]]


_COMPRESSED = {".gz": gzip.open, ".bz2": bz2.open, ".xz": lzma.open}


def _open_text(path: Path, mode: str):
    opener = _COMPRESSED.get(path.suffix)
    if opener is not None:
        return io.TextIOWrapper(opener(path, mode + "b"), encoding="utf-8")
    return open(path, mode, encoding="utf-8")


def _numbers(path, lineno, fields, n, what):
    if len(fields) != n:
        raise FormatError(path, f"{what} needs {n} fields after the tag, got {len(fields)}", lineno)
    try:
        values = [float(f) for f in fields]
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise FormatError(path, f"{what}: {bad!r} is not a number", lineno) from None
    if not all(map(_in_range, values)):
        bad = next(f for f, v in zip(fields, values, strict=True) if not _in_range(v))
        raise FormatError(
            path, f"{what}: {bad!r} is not a finite number below {MAX_MAGNITUDE:g}", lineno
        )
    if not all(f.isascii() for f in fields):
        bad = next(f for f in fields if not f.isascii())
        raise FormatError(path, f"{what}: {bad!r} is not a number (ASCII digits)", lineno)
    return values


def _in_range(value: float) -> bool:
    return abs(value) < MAX_MAGNITUDE  # False for inf and NaN too


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _vertex_id(path, lineno, text, what) -> int:
    try:
        if not (text.isascii() and text.lstrip("+-").isdigit()):
            raise ValueError(text)
        value = int(text)
    except ValueError:
        raise FormatError(path, f"{what}: vertex id {text!r} is not an integer", lineno) from None
    if value < 0:
        raise FormatError(path, f"{what}: vertex id {value} is negative", lineno)
    if value >= 2**63:
        raise FormatError(path, f"{what}: vertex id {text[:24]} is too large (>= 2^63)", lineno)
    return value


def read_g2o(source) -> PoseGraphFile:
    """Read a 2-D g2o file (a path, ``.gz``/``.bz2``/``.xz`` allowed, or an open text file).

    Raises :class:`tslam.errors.FormatError` with the line number on a malformed line (wrong
    field count, a non-number, an unknown tag, a vertex defined twice, an information matrix
    that is not positive definite, ``FIX`` of an unknown vertex), and for a file with no edges,
    a graph that is not connected, or a file that cannot be read (a folder, a corrupt archive,
    a byte that is not UTF-8: with its line).
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.exists():
            raise FormatError(path, "no such file")
        opener = _COMPRESSED.get(path.suffix, open)
        try:
            with opener(path, "rb") as fh:
                data = fh.read()
        except (OSError, EOFError, lzma.LZMAError, zlib.error) as exc:
            reason = getattr(exc, "strerror", None) or exc
            raise FormatError(path, f"cannot read the file ({reason})") from None
        return _parse(decode_utf8(data, path).split("\n"), path)
    return _parse(source, getattr(source, "name", "<stream>"))


def _check_connected(path, ids, edges, vertex_lines: dict) -> None:
    """Every vertex reachable from the first through the edges (union-find over the ids)."""
    parent = np.arange(len(ids))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a, b in np.searchsorted(ids, edges):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(k) for k in range(len(ids))])
    n_components = len(np.unique(roots))
    if n_components == 1:
        return
    alone = np.flatnonzero(roots != roots[0])
    vid = int(ids[alone[0]])
    touching = np.isin(edges, vid).any()
    what = (
        f"vertex {vid} is in another component than vertex {int(ids[0])}"
        if touching
        else f"vertex {vid} is in no edge"
    )
    raise FormatError(
        path,
        f"the pose graph is not connected ({n_components} components): {what}",
        vertex_lines.get(vid),
    )


def _parse(lines, path) -> PoseGraphFile:
    vertices: dict[int, list[float]] = {}
    vertex_lines: dict[int, int] = {}
    edges, meas, upper, fixed = [], [], [], []
    fixed_lines, edge_lines = [], []
    try:
        for lineno, line in enumerate(lines, start=1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            tag, rest = fields[0], fields[1:]
            if tag == "VERTEX_SE2":
                if len(rest) != 4:
                    raise FormatError(
                        path, f"VERTEX_SE2 needs 4 fields after the tag, got {len(rest)}", lineno
                    )
                vid = _vertex_id(path, lineno, rest[0], "VERTEX_SE2")
                values = _numbers(path, lineno, rest[1:], 3, "VERTEX_SE2")
                if vid in vertices:
                    raise FormatError(path, f"VERTEX_SE2 {vid} is defined twice", lineno)
                vertices[vid] = values
                vertex_lines[vid] = lineno
            elif tag == "EDGE_SE2":
                if len(rest) != 11:
                    raise FormatError(
                        path, f"EDGE_SE2 needs 11 fields after the tag, got {len(rest)}", lineno
                    )
                i = _vertex_id(path, lineno, rest[0], "EDGE_SE2")
                j = _vertex_id(path, lineno, rest[1], "EDGE_SE2")
                if i == j:
                    raise FormatError(path, f"EDGE_SE2 joins vertex {i} to itself", lineno)
                values = _numbers(path, lineno, rest[2:], 9, "EDGE_SE2")
                edges.append((i, j))
                edge_lines.append(lineno)
                meas.append(values[:3])
                upper.append(values[3:])
            elif tag == "FIX":
                if not rest:
                    raise FormatError(path, "FIX needs at least one vertex id", lineno)
                for text in rest:
                    fixed.append(_vertex_id(path, lineno, text, "FIX"))
                    fixed_lines.append(lineno)
            else:
                raise FormatError(
                    path,
                    f"unknown tag {tag!r} (a 2-D pose graph has VERTEX_SE2, EDGE_SE2 and FIX)",
                    lineno,
                )
    except (UnicodeDecodeError, OSError, EOFError, lzma.LZMAError) as exc:
        raise FormatError(path, f"cannot read the file ({exc})") from None
    if not edges:
        raise FormatError(path, "no EDGE_SE2 lines: not a 2-D pose graph")
    information = information_from_upper(np.asarray(upper, dtype=float))
    # positive definite <=> a Cholesky factor exists: leading minors all positive
    minors = np.stack(
        [
            information[:, 0, 0],
            information[:, 0, 0] * information[:, 1, 1] - information[:, 0, 1] ** 2,
            np.linalg.det(information),
        ],
        axis=1,
    )
    bad = np.flatnonzero(~np.all(minors > 0, axis=1))
    if len(bad):
        raise FormatError(
            path,
            "EDGE_SE2: the information matrix is not positive definite",
            edge_lines[int(bad[0])],
        )
    edges_arr = np.asarray(edges, dtype=np.int64)
    ids = np.unique(np.concatenate([np.fromiter(vertices, dtype=np.int64), edges_arr.ravel()]))
    _check_connected(path, ids, edges_arr, vertex_lines)
    poses = np.full((len(ids), 3), np.nan)
    for vid, values in vertices.items():
        poses[np.searchsorted(ids, vid)] = values
    for vid, lineno in zip(fixed, fixed_lines, strict=True):
        k = np.searchsorted(ids, vid)
        if k >= len(ids) or ids[k] != vid:
            raise FormatError(
                path, f"FIX names vertex {vid}, which the file does not define", lineno
            )
    return PoseGraphFile(
        ids=ids,
        poses=poses,
        edges=edges_arr,
        measurements=np.asarray(meas, dtype=float),
        information=information,
        fixed=np.asarray(sorted(set(fixed)), dtype=np.int64),
    )


def write_g2o(graph: PoseGraphFile, path) -> Path:
    """Write ``graph`` as g2o text (compressed if ``path`` ends in ``.gz``, ``.bz2`` or ``.xz``);
    vertices with a NaN pose are left out (as in files that have only edges). Numbers use
    ``repr`` precision, so ``read_g2o(write_g2o(g))`` returns the same arrays."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _open_text(path, "w") as fh:
        for vid, pose in zip(graph.ids, graph.poses, strict=True):
            if np.all(np.isfinite(pose)):
                x, y, theta = (repr(float(v)) for v in pose)
                fh.write(f"VERTEX_SE2 {int(vid)} {x} {y} {theta}\n")
        for (i, j), z, info in zip(graph.edges, graph.measurements, graph.information, strict=True):
            numbers = " ".join(repr(float(v)) for v in (*z, *upper_from_information(info)))
            fh.write(f"EDGE_SE2 {int(i)} {int(j)} {numbers}\n")
        if len(graph.fixed):
            fh.write("FIX " + " ".join(str(int(v)) for v in graph.fixed) + "\n")
    return path


def first_vertices(graph: PoseGraphFile, n: int) -> PoseGraphFile:
    """The subgraph of the ``n`` lowest vertex ids and the edges among them."""
    keep_ids = graph.ids[: int(n)]
    keep = np.isin(graph.edges, keep_ids).all(axis=1)
    return PoseGraphFile(
        ids=keep_ids.copy(),
        poses=graph.poses[: int(n)].copy(),
        edges=graph.edges[keep].copy(),
        measurements=graph.measurements[keep].copy(),
        information=graph.information[keep].copy(),
        fixed=graph.fixed[np.isin(graph.fixed, keep_ids)].copy(),
    )


def with_false_loop_closures(
    graph: PoseGraphFile, fraction: float = 0.1, seed: int = 0, max_translation: float = 10.0
) -> tuple[PoseGraphFile, np.ndarray]:
    """``graph`` plus ``round(fraction * n_edges)`` false loop closures, appended after its edges.

    Each joins a random pair of vertices ``(i, j)``, ``i < j`` not consecutive ids, drawn
    uniformly (``numpy.random.default_rng(seed)``), with a random relative pose: ``x, y``
    uniform in ``[-max_translation, max_translation]`` metres, ``theta`` uniform in
    ``[-pi, pi)``, and the information matrix of the graph's last edge that is not between
    consecutive ids (a loop closure's), or of its last edge. Returns ``(new graph, is_false
    (E',) bool)``.
    """
    rng = np.random.default_rng(seed)
    n_false = int(round(fraction * graph.n_edges))
    ids = graph.ids
    pairs = []
    while len(pairs) < n_false:
        a, b = np.sort(rng.choice(len(ids), 2, replace=False))
        if b - a > 1:
            pairs.append((ids[a], ids[b]))
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    z = np.column_stack(
        [
            rng.uniform(-max_translation, max_translation, (n_false, 2)),
            rng.uniform(-np.pi, np.pi, n_false),
        ]
    )
    rows = np.searchsorted(ids, graph.edges)
    loops = np.flatnonzero(rows[:, 1] != rows[:, 0] + 1)
    template = graph.information[loops[-1] if len(loops) else -1]
    new = PoseGraphFile(
        ids=ids.copy(),
        poses=graph.poses.copy(),
        edges=np.vstack([graph.edges, pairs]),
        measurements=np.vstack([graph.measurements, z]),
        information=np.concatenate([graph.information, np.repeat(template[None], n_false, 0)]),
        fixed=graph.fixed.copy(),
    )
    is_false = np.zeros(new.n_edges, dtype=bool)
    is_false[graph.n_edges :] = True
    return new, is_false
