"""The paper's grid particle filter (tSLAM, Pearson et al. 2013 section II-F), back-end ``pf``.

``N_P`` particles, each a pose and its own contact-probability map (:mod:`tslam.grid`). Once per
whisk (per :class:`~tslam.backends.base.Step`), in this order:

1. **Motion.** Each particle moves by the input odometry plus its own noise:
   ``pose_i = pose_i (+) (odometry + motion_noise_scale * odometry_sigma * z_i)``,
   ``z = rng.standard_normal((N, 3))``, channels x forward, y left, theta (the paper's
   ``dPsi_IN`` with noise statistic ``lambda sigma``). The first step has no motion: every
   particle starts at ``context.initial_pose`` (the paper's ``Psi_1^PF = Psi_1^GT``). With
   ``proposal_samples = K > 1`` (shaft model only) each particle draws K such motions and
   keeps one in proportion to its likelihood (:func:`sampled_proposal`; its weight then grows
   by the candidates' mean likelihood instead of step 2's).
2. **Weight.** The likelihood of the whisk's observations in the particle's map *before* this
   whisk is fused (the standard order): each estimated contact contributes
   ``max(p, likelihood_floor)`` of its cell, each swept free tip point ``max(1 - p, floor)``
   raised to ``free_weight``; ``log w_i += likelihood_gain * sum of logs``, then the weights
   are normalised. The paper does not say which observations score a particle. By default
   (``free_weight=None``) the free points score in localisation (against the true map) and not
   in SLAM, where only the contacts do (the free points are still fused into the maps): scored
   against a particle's own map, free tips that pass near its blobs pull the estimate away
   from surfaces every whisk, and full SLAM was then worse than its input on every log tried
   (docs/particle_filter.md).
3. **Output.** The pose of the particle with the highest normalised weight (the paper's
   highest-posterior particle), ties to the lowest index. After the last whisk,
   :meth:`ParticleFilter.smoothed` gives a second estimate: the final highest-posterior
   particle's own path, back through its ancestors (the path that built the map it outputs).
4. **Resample** (``resample="every-step"``, the paper's choice, or ``"neff"``: only when the
   effective sample size falls below ``neff_threshold * N``) with low-variance resampling
   (:func:`tslam.resampling.low_variance_resample`, one ``rng.random()`` per resampling).
   Weights are then reset to equal. Copying a particle copies its map's tile table only.
   With ``regularise_bandwidth = h > 0`` the resampled cloud is then jittered by a kernel
   that keeps its mean and covariance (Liu and West's shrinkage): see step 6.
5. **Fuse** this whisk into each map (modes ``slam`` and ``mapping``): every free tip point
   lowers its cell by ``free_strength`` nats of log-odds (clamped at ``p_min``); then every
   contact adds ``n_blob`` Gaussian blobs at its cell: increments
   ``n_blob * blob_strength * exp(-d^2 / (2 r_blob^2))`` nats for cells whose centres are within
   ``blob_cutoff * r_blob`` of the contact cell's centre (clamped at ``p_max``). ``r_blob`` is
   the blob's standard deviation. Because log-odds add, fusing ``n_blob`` identical blobs is
   a blob ``n_blob`` times as strong; ``n_blob`` is kept as the paper's parameter (its
   reference [16], which defines the blob, was not available to check another reading, such
   as blobs spread along the shaft). Fusing after resampling is the same maths as before it
   (copies of a particle share its pose until the next motion) and lets copies share the
   update.
6. **Regularise** (``regularise_bandwidth = h > 0``, only after a resampling; off by
   default, the paper has none): every particle moves to
   ``mean + a (x_i - mean) + h S z_i``, ``a = sqrt(1 - h^2)``, ``z = rng.standard_normal((N,
   3))``, where ``mean`` and ``S S = Sigma`` are the weighted mean (circular in heading) and
   weighted covariance (heading wrapped) of the cloud *before* the resampling, ``S`` the
   symmetric square root (:func:`regularise`). The jitter spreads the copies of one parent
   apart; the shrinkage towards the mean cancels what the jitter adds, so the cloud's mean
   and covariance are, in expectation, those of the weighted cloud it was resampled from
   (a regularised particle filter without its overdispersion). It comes after the fuse, so a
   particle's map is built at the pose that was weighed, and the jitter acts like extra
   motion before the next whisk.

Maps start at ``p_prior`` everywhere. They are ``extent_m`` square (default 4 m: 320 cells of
12.5 mm), centred on the arena's centre when the log carries its arena, else on the initial pose
(``map_centre="auto"``; or ``"arena"``, ``"initial-pose"``, ``[x, y]``). Points outside the map
read as the background value and are not fused; with ``grow_map`` (the laser settings' choice:
a building may be larger than any extent set in advance) the maps grow instead, by whole tiles,
before a fusion would reach past them (:meth:`tslam.grid.SharedGrids.grow_to_cover`).

Modes: ``slam`` (all the above); ``localisation`` (one fixed map, no fusing: the true arena
rasterised and feathered, :func:`tslam.grid.feathered_map`, ``p_surface`` on surfaces falling
linearly to ``p_background`` at ``feather_m`` = 50 mm either side); ``mapping`` (the paper's
``lambda = 0``: no motion noise; the ``N_P`` particles would then all be the same particle, so
one is run, which draws no random numbers and gives the same map and poses).

Storage: maps are :class:`tslam.grid.SharedGrids` (copy-on-write tiles of ``tile_cells``
cells); the hot loops are numba kernels. :mod:`tslam.backends.pf_reference` computes the same
maths plainly with whole per-particle maps, and the tests check the two agree.

Modules: :mod:`~.settings` (``Settings``), :mod:`~.model` (the fixed quantities of a run),
:mod:`~.observations` (what the filter reads of a step), :mod:`~.clearance` (the shaft model and
its numba kernel), :mod:`~.maths` (motion, weights, regularisation), :mod:`~.filter` (the
back-end's class).
"""

from tslam.backends.particle_filter.clearance import (
    FREE_TABLE_CELLS_PER_SIGMA,
    FREE_TABLE_REACH_SIGMAS,
    _log_ndtr,
    clearance_log_likelihood,
    free_term,
    free_term_table,
)
from tslam.backends.particle_filter.filter import ParticleFilter
from tslam.backends.particle_filter.maths import (
    deviations,
    first_copy,
    groups_of,
    motion,
    noisy_increments,
    normalised_log_weights,
    regularise,
    sampled_proposal,
    spread_about,
    weighted_mean_pose,
)
from tslam.backends.particle_filter.model import Model, build_model, map_centre
from tslam.backends.particle_filter.observations import (
    contact_directions,
    contacts_from_deflection,
    free_group_size,
    observations,
    shaft_points,
    whisker_sweep,
)
from tslam.backends.particle_filter.settings import Settings, effective_free_weight

__all__ = [
    "FREE_TABLE_CELLS_PER_SIGMA",
    "FREE_TABLE_REACH_SIGMAS",
    "Model",
    "ParticleFilter",
    "Settings",
    "_log_ndtr",
    "build_model",
    "clearance_log_likelihood",
    "contact_directions",
    "contacts_from_deflection",
    "deviations",
    "effective_free_weight",
    "first_copy",
    "free_group_size",
    "free_term",
    "free_term_table",
    "groups_of",
    "map_centre",
    "motion",
    "noisy_increments",
    "normalised_log_weights",
    "observations",
    "regularise",
    "sampled_proposal",
    "shaft_points",
    "spread_about",
    "weighted_mean_pose",
    "whisker_sweep",
]
