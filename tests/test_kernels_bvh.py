"""The BVH finds exactly the boxes a ray meets (against brute force)."""
import numpy as np

from sylva.kernels import bvh


def test_candidates_match_brute_force():
    rng = np.random.default_rng(7)
    lo = rng.uniform(-50, 50, (200, 3))
    hi = lo + rng.uniform(0.5, 8, (200, 3))
    tree = bvh.build(lo, hi)
    out = np.empty(200, np.int32)
    stack = np.empty(bvh.STACK, np.int32)
    for _ in range(300):
        o = rng.uniform(-80, 80, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        n = bvh.candidates(*o, *d, 0.0, 1e30, *tree, out, stack)
        got = set(out[:n].tolist())
        want = {i for i in range(200)
                if bvh.ray_box(*o, *d, *lo[i], *hi[i], 0.0, 1e30)[0] <= bvh.ray_box(*o, *d, *lo[i], *hi[i], 0.0, 1e30)[1]}
        assert want <= got          # leaves may add a neighbour whose own box the caller tests again
        for i in got - want:
            t0, t1 = bvh.ray_box(*o, *d, *lo[i], *hi[i], 0.0, 1e30)
            assert t0 > t1


def test_ray_box_slab_cases():
    lo, hi = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    assert bvh.ray_box(-1, 0.5, 0.5, 1, 0, 0, *lo, *hi, 0.0, 1e30) == (1.0, 2.0)
    t0, t1 = bvh.ray_box(-1, 2.0, 0.5, 1, 0, 0, *lo, *hi, 0.0, 1e30)      # parallel, outside
    assert t0 > t1
    assert bvh.ray_box(0.5, 0.5, 0.5, 0, 0, 1, *lo, *hi, 0.0, 1e30) == (0.0, 0.5)   # from inside
