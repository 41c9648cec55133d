"""Settings of the ``pf`` back-end (:mod:`tslam.backends.particle_filter`): one pydantic model,
the paper's names where it has them, and the defaults they resolve to."""

from __future__ import annotations

from typing import Literal

import pydantic


class Settings(pydantic.BaseModel):
    """Settings of the ``pf`` back-end; the paper's names where it has them."""

    model_config = pydantic.ConfigDict(extra="forbid")

    mode: Literal["slam", "localisation", "mapping"] = pydantic.Field(
        "slam",
        description="slam: a map per particle; localisation: one fixed true map; mapping: the "
        "paper's lambda = 0, one particle on the true path",
    )
    n_particles: int = pydantic.Field(100, ge=1, description="N_P")
    p_prior: float = pydantic.Field(0.1, gt=0, lt=1, description="initial cell probability")
    r_blob: float = pydantic.Field(0.025, gt=0, description="blob standard deviation, m")
    n_blob: int = pydantic.Field(4, ge=0, description="blobs fused per contact")
    blob_strength: float = pydantic.Field(
        0.6, ge=0, description="log-odds added at a blob's centre, nats per blob"
    )
    blob_cutoff: float = pydantic.Field(2.0, ge=0, description="blob reach, in r_blob")
    blob_side: Literal["both", "beyond", "ahead"] = pydantic.Field(
        "both", description="whole blob, or only the half beyond the contact (contact_directions)"
    )
    free_strength: float = pydantic.Field(
        0.4, ge=0, description="log-odds removed per swept free tip point, nats"
    )
    p_min: float = pydantic.Field(0.01, gt=0, lt=1, description="lower bound of a cell")
    p_max: float = pydantic.Field(0.99, gt=0, lt=1, description="upper bound of a cell")
    likelihood_floor: float = pydantic.Field(
        0.0, ge=0, lt=1, description="least per-point likelihood"
    )
    fuse_order: Literal["free-first", "contacts-first"] = pydantic.Field(
        "free-first",
        description="order of a whisk's map updates (the second wins in a shared cell)",
    )
    output: Literal["best", "mean"] = pydantic.Field(
        "best",
        description="output the highest-posterior particle's pose (the paper) or the "
        "weighted mean pose",
    )
    contact_point: Literal["tip", "deflection"] = pydantic.Field(
        "tip", description="a contact at the whisker tip (the paper), or where its bending says"
    )
    overshoot_deg: float = pydantic.Field(
        3.0, gt=0, description="base rotation after contact (contact_point=deflection), degrees"
    )
    free_weight: float | None = pydantic.Field(
        None,
        ge=0,
        description="exponent of the free points' likelihood (0: only contacts score a "
        "particle); None: 1 in localisation, 0 in slam (measured: docs/particle_filter.md)",
    )
    free_reward: Literal["full", "penalty-only"] = pydantic.Field(
        "full", description="free points: log(1 - p), or capped at log(1 - p_prior)"
    )
    p_miss: float = pydantic.Field(
        0.0, ge=0, lt=1, description="probability a whisker misses a contact (robust sweep term)"
    )
    likelihood_gain: float = pydantic.Field(
        1.0,
        gt=0,
        le=1,
        description="exponent of a whisk's whole likelihood (tempering; 1: the paper's filter)",
    )
    resample: Literal["every-step", "neff"] = pydantic.Field(
        "every-step",
        description="resample after every whisk (the paper), or when N_eff < neff_threshold * N",
    )
    smoothed_output: bool = pydantic.Field(
        True,
        description="also give the final highest-posterior particle's whole path (its ancestry; "
        "poses_smoothed.tum); keeps every step's particle poses, float32",
    )
    neff_threshold: float = pydantic.Field(
        0.5, gt=0, le=1, description="resample when N_eff < this * N (resample='neff')"
    )
    motion_noise_scale: float = pydantic.Field(1.0, ge=0, description="times odometry_sigma")
    proposal: Literal["odometry", "scan-match"] = pydantic.Field(
        "odometry",
        description="motion from the step's odometry, or from its scan-matched increment "
        "(tslam.matching.scan_odometry, laser logs)",
    )
    regularise_bandwidth: float = pydantic.Field(
        0.0,
        ge=0,
        lt=1,
        description="h of the moment-keeping kernel jitter after each resampling (step 6 of "
        "the module docstring; Liu and West's shrinkage); 0: off (the paper)",
    )
    proposal_samples: int = pydantic.Field(
        1,
        ge=1,
        le=64,
        description="clearance model: K motion samples per particle, one kept in proportion "
        "to its tempered likelihood, the weight times their mean (1: the plain motion update)",
    )
    extent_m: float = pydantic.Field(4.0, gt=0, description="map side, m")
    grow_map: bool = pydantic.Field(
        False,
        description="grow the maps by whole tiles wherever the particles' updates reach past "
        "them (SLAM and mapping; a building larger than extent_m), else such cells are dropped",
    )
    resolution_m: float = pydantic.Field(0.0125, gt=0, description="cell side, m")
    map_centre: Literal["auto", "arena", "initial-pose"] | tuple[float, float] = pydantic.Field(
        "auto",
        description="the maps' centre: the arena's when the log carries it, else the initial "
        "pose (auto); or [x, y], m",
    )
    tile_cells: int = pydantic.Field(
        64,
        ge=1,
        le=1024,
        description="shared tile side, cells (64: 0.8 m; benchmarks/bench_pf.py measures 8-64)",
    )
    feather_m: float = pydantic.Field(0.05, gt=0, description="localisation map feathering, m")
    p_solid: float = pydantic.Field(0.9, gt=0, lt=1, description="localisation map, in solid")
    solid_depth_m: float | None = pydantic.Field(
        None, gt=0, description="localisation map: solid deeper than this reads as free (None: off)"
    )
    p_free_space: float = pydantic.Field(
        0.1, gt=0, lt=1, description="localisation map, in free space"
    )
    localisation_model: Literal["feathered", "clearance"] = pydantic.Field(
        "feathered",
        description="localisation: score against the feathered map at the tips (the paper), "
        "or against the true geometry's signed distance along the whiskers' shafts",
    )
    clearance_resolution_m: float = pydantic.Field(
        0.005, gt=0, description="localisation_model=clearance: cell of the distance map, m"
    )
    tabulate_free_term: bool = pydantic.Field(
        True,
        description="clearance model: read the swept-point term from a table (free_term_table; "
        "the formula to 1e-6 nats, 2x faster), or compute an erfc and a log per point",
    )
    shaft_fractions: tuple[float, ...] = pydantic.Field(
        (0.4, 0.7, 1.0), description="clearance model: points along each shaft (1 = the tip)"
    )
    contact_sigma_m: float = pydantic.Field(
        0.015, gt=0, description="clearance model: the touching shaft's nearest approach, m"
    )
    contact_floor: float = pydantic.Field(
        0.05, ge=0, lt=1, description="clearance model: least likelihood of a contact"
    )
    free_sigma_m: float = pydantic.Field(
        0.02, gt=0, description="clearance model: a swept shaft point's distance noise, m"
    )
    free_floor: float = pydantic.Field(
        0.1, ge=0, lt=1, description="clearance model: least likelihood of a swept point"
    )
    pressed_deg: float = pydantic.Field(
        3.0,
        ge=0,
        description="clearance model: a touching whisker whose sweep spans less than this "
        "(degrees, first to last sweep tip seen from its base) was pressed against a surface "
        "from the start: none of its samples is swept free and its contact only says the "
        "shaft is at or inside the surface (0: off)",
    )

    @pydantic.model_validator(mode="after")
    def _bounds(self):
        if not self.p_min < self.p_prior < self.p_max:
            raise ValueError("need p_min < p_prior < p_max")
        if self.localisation_model != "feathered" and self.mode != "localisation":
            raise ValueError("localisation_model applies to mode=localisation only")
        if not self.shaft_fractions or not all(0 < f <= 1 for f in self.shaft_fractions):
            raise ValueError("shaft_fractions: one or more numbers in (0, 1]")
        if self.proposal_samples > 1 and self.localisation_model != "clearance":
            raise ValueError("proposal_samples > 1 needs localisation_model=clearance")
        return self


def effective_free_weight(s: Settings) -> float:
    """``free_weight``, its default resolved: the free points score a particle against the
    given map in localisation (1) but not against its own map in SLAM (0)."""
    if s.free_weight is not None:
        return s.free_weight
    return 1.0 if s.mode == "localisation" else 0.0
