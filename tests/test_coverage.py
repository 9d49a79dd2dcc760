"""Do demonstrations lie where the pool has trajectories (asqrl.coverage)?"""

import numpy as np

from asqrl.coverage import coverage_warning, far_endpoints, outside_range


def test_a_feature_beyond_the_pools_range_is_named_with_how_far():
    pool = np.column_stack([np.linspace(0, 10, 50), np.linspace(-1, 1, 50)])
    demos = np.array([[5.0, 0.0], [10.4, 0.0], [12.0, -1.5], [-0.2, 0.9]])
    problems = outside_range(pool, demos, ["laptop", "table"])
    # laptop: 12 lies 2 (20%) above [0, 10]; 10.4 is within the 5% margin, -0.2 too; table: -1.5 is 25% below [-1, 1]
    assert problems == ["laptop: 1 of 4 above the pool's range [0, 10] by up to 2 (20% of it)",
                        "table: 1 of 4 below the pool's range [-1, 1] by up to 0.5 (25% of it)"]
    assert outside_range(pool, demos[:1], ["laptop", "table"]) == []
    assert outside_range(pool, demos[1:2], ["laptop", "table"], margin=0.01) == [
        "laptop: 1 of 1 above the pool's range [0, 10] by up to 0.4 (4% of it)"]


def test_endpoints_far_from_every_pool_start_or_end():
    pool = np.zeros((3, 2, 3))
    pool[:, 1] = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    demos = np.array([[[0.01, 0, 0], [1, 0, 0.2]], [[0, 0, 0], [0, 1, 0]]])
    assert far_endpoints(pool, demos, ["a.csv", "b.csv"]) == [
        "1 of 2 recorded ends lie farther than 0.05 m from every pool trajectory's end, up to 0.200 m (a.csv)"]
    assert far_endpoints(pool, demos, ["a.csv", "b.csv"], distance=0.5) == []


def test_one_line_or_none():
    assert coverage_warning([]) is None
    line = coverage_warning(["x: far", "y: farther"])
    assert "\n" not in line and line.endswith("there: x: far; y: farther")
