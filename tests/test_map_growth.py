"""Maps that grow where the robot goes (``grow_map``): every cell keeps its value, and a run on
grown maps is the run on a map large enough from the start."""

import numpy as np
from test_grid import L_MAX, L_MIN, dense_fuse, random_observations

from tslam import grid
from tslam.backends.particle_filter import ParticleFilter
from tslam.run import run


def test_grids_grown_along_a_path_match_a_large_grid_cell_for_cell():
    """A path walks out of a 2 x 2 tile grid; grown before each fuse to cover the update, every
    grid equals, cell for cell, a per-cell oracle on a large grid of the same lattice, and new
    cells read the background."""
    rng = np.random.default_rng(5)
    tile, res, fill = 4, 0.05, -220
    small = grid.GridSpec((0.0, 0.0), res, 2 * tile, 2 * tile, tile)
    big = grid.GridSpec((-4.0, -4.0), res, 40 * tile, 40 * tile, tile)  # same lattice
    kernel = grid.blob_kernel(0.05, res, 2.0, 240)
    n = 3
    grids = grid.SharedGrids(small, n, fill, L_MIN, L_MAX)
    dense = [np.full((big.ny, big.nx), fill, np.int16) for _ in range(n)]
    poses = np.tile([0.2, 0.2, 0.0], (n, 1))
    grown = 0
    for _ in range(40):
        poses = poses + rng.normal([0.06, -0.03, 0.0], [0.02, 0.02, 0.3], poses.shape)
        contacts, free = random_observations(rng, 3, 12)
        reach = 0.3
        grown += grids.grow_to_cover(poses[:, :2].min(0) - reach, poses[:, :2].max(0) + reach)
        idx = np.sort(rng.integers(0, n, n))
        grids.resample(idx)
        dense = [dense[i].copy() for i in idx]
        poses = poses[idx]
        starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        grids.fuse(poses, starts, contacts, free, -40, kernel, reach)
        dense = [
            dense_fuse(d, p, contacts, free, -40, kernel, big)
            for d, p in zip(dense, poses, strict=True)
        ]
        grids.check()
        s = grids.spec
        ox = int(round((s.origin[0] - big.origin[0]) / res))
        oy = int(round((s.origin[1] - big.origin[1]) / res))
        for i in range(n):
            want = dense[i][oy : oy + s.ny, ox : ox + s.nx]
            np.testing.assert_array_equal(grids.dense(i), want)
            outside = np.ones(dense[i].shape, bool)
            outside[oy : oy + s.ny, ox : ox + s.nx] = False
            assert np.all(dense[i][outside] == fill)  # the oracle wrote nothing the grid lacks
    assert 2 <= grown <= 10  # it grew, by large steps, not at every whisk
    assert grids.spec.nx > small.nx and grids.spec.origin[1] < small.origin[1]


def test_a_covered_box_leaves_the_grid_as_it_is():
    spec = grid.GridSpec((0.0, 0.0), 0.1, 8, 8, tile=4)
    grids = grid.SharedGrids(spec, 2, -100, L_MIN, L_MAX)
    assert not grids.grow_to_cover((0.1, 0.1), (0.7, 0.7))
    assert grids.spec is spec


def test_a_pf_run_on_grown_maps_is_the_run_on_a_map_large_enough_from_the_start():
    """SLAM in the 3 m arena on a 1 m map that grows, against the same lattice 5 m wide from the
    start (the arena centre at both centres): the same poses, bit for bit, the same map. Without
    growing, the 1 m map loses every update past it and the run differs."""
    settings = dict(n_particles=8, tile_cells=16, resolution_m=0.0125)

    def pf(**more):
        return run("shrewbot-arena", "pf", {**settings, **more}, max_steps=150)

    grown = pf(extent_m=1.0, grow_map=True)
    large = pf(extent_m=1.0 + 2 * 10 * 16 * 0.0125)  # ten tiles more on every side
    small = pf(extent_m=1.0)
    np.testing.assert_array_equal(grown.poses, large.poses)
    assert grown.diagnostics["map_cells"][0] > 80
    assert not np.array_equal(small.poses, large.poses)
    assert ParticleFilter.Settings().grow_map is False  # touch default: the arena's map
