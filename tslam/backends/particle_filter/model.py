"""The filter's fixed quantities (:class:`Model`): the map's grid, the log-odds bounds and
likelihood tables, the blob, the localisation map and the shaft model's distance map, derived
once from the settings and the run context (shared by the fast filter and the reference)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tslam import grid
from tslam.backends.base import RunContext
from tslam.backends.particle_filter.clearance import free_term_table
from tslam.backends.particle_filter.settings import Settings, effective_free_weight
from tslam.errors import TslamError


@dataclass(frozen=True)
class Model:
    """The filter's fixed quantities, derived once from the settings and the run context."""

    spec: grid.GridSpec
    fill: int  # background value, log-odds units
    l_min: int
    l_max: int
    log_p: np.ndarray  # (l_max - l_min + 1,) log-likelihood of a contact by cell value
    log_1mp: np.ndarray  # same, of a free tip point
    kernel: tuple[np.ndarray, np.ndarray, np.ndarray]  # blob (dy, dx, value units)
    free_delta: int  # log-odds units added per free point (<= 0)
    blob_reach_m: float
    base: np.ndarray | None  # (ny, nx) localisation map, units, or None
    score_free: bool = True  # False when the free points' weight is 0
    clearance: np.ndarray | None = None  # (ny, nx) signed distance, m (clearance model)
    clearance_spec: grid.GridSpec | None = None
    free_weight: float = 1.0
    # the swept-point term tabulated (free_term_table); empty where it is computed exactly
    free_table: np.ndarray = field(default_factory=lambda: np.zeros(0))
    free_table_start: float = 0.0
    free_table_step: float = 1.0


def map_centre(setting, context: RunContext) -> np.ndarray:
    """The map's centre (world metres) for the ``map_centre`` setting (the package docstring)."""
    if isinstance(setting, tuple | list):
        return np.asarray(setting, dtype=float)
    if setting == "initial-pose" or (setting == "auto" and context.arena is None):
        return np.asarray(context.initial_pose, dtype=float)[:2].copy()
    if context.arena is None:
        raise TslamError("map_centre='arena' needs a log that carries its arena")
    x0, x1, y0, y1 = context.arena.bounds
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])


def build_model(context: RunContext, s: Settings) -> Model:
    """The :class:`Model` of a run (shared by the fast filter and the reference)."""
    table = {}
    if s.mode == "localisation" and context.arena is None:
        raise TslamError(
            "mode=localisation needs the true map: a log that carries its arena (simulated logs do)"
        )
    centre = map_centre(s.map_centre, context)
    spec = grid.GridSpec.centred(centre, s.extent_m, s.resolution_m, s.tile_cells)
    l_min, l_max = (int(v) for v in grid.units_from_probability([s.p_min, s.p_max]))
    base = None
    clearance_map = clearance_spec = None
    if s.mode == "localisation" and s.localisation_model == "clearance":
        if context.array is None:
            raise TslamError("localisation_model=clearance needs a whisker array (whisker logs)")
        clearance_spec = grid.GridSpec.centred(centre, s.extent_m, s.clearance_resolution_m)
        clearance_map = grid.rasterise_clearance(context.arena, clearance_spec)
        if s.tabulate_free_term:
            values, start, step = free_term_table(s.free_sigma_m, s.free_floor)
            table = {"free_table": values, "free_table_start": start, "free_table_step": step}
    if s.mode == "localisation":
        clearance = grid.rasterise_clearance(context.arena, spec)
        p = grid.feathered_map(clearance, s.feather_m, s.p_solid, s.p_free_space, s.solid_depth_m)
        base = np.clip(grid.units_from_probability(p), l_min, l_max).astype(np.int16)
        fill = int(np.clip(grid.units_from_probability(s.p_free_space), l_min, l_max))
    else:
        fill = int(grid.units_from_probability(s.p_prior))
    log_p, log_1mp = grid.log_likelihood_tables(l_min, l_max, s.likelihood_floor)
    if s.free_reward == "penalty-only":
        # a free point gains nothing from known-free cells over unexplored ones (see the doc)
        log_1mp = np.minimum(log_1mp, np.log1p(-s.p_prior))
    free_weight = effective_free_weight(s)
    if free_weight != 1.0:
        log_1mp = free_weight * log_1mp
    kernel = grid.blob_kernel(
        s.r_blob, s.resolution_m, s.blob_cutoff, s.n_blob * s.blob_strength * grid.UNITS_PER_NAT
    )
    return Model(
        spec=spec,
        fill=fill,
        l_min=l_min,
        l_max=l_max,
        log_p=log_p,
        log_1mp=log_1mp,
        kernel=kernel,
        free_delta=-int(round(s.free_strength * grid.UNITS_PER_NAT)),
        blob_reach_m=s.blob_cutoff * s.r_blob + s.resolution_m,
        base=base,
        score_free=free_weight > 0,
        clearance=clearance_map,
        clearance_spec=clearance_spec,
        free_weight=free_weight,
        **table,
    )
