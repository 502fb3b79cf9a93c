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
        n = bvh.candidates(*o, *d, 0.0, 1e30, tree, out, stack)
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


def test_a_camera_ray_through_more_trees_than_any_fixed_buffer_sees_them_all(tmp_path):
    """120 unit cubes of density 0.02 in a row on the camera's axis: the centre
    pixel's opacity is 1 - exp(-120 * 0.02) (closed form). A fixed hit buffer (it
    was 64 entries) drops the trees past it and leaves the pixel too clear."""
    import math

    from pxr import Gf

    from helpers_stages import box_asset, stage_with_volumes
    from sylva import registry
    from sylva.scene import scene_index

    path, dims = box_asset(tmp_path, n=5, value=0.02)             # 5 points of 0.25: a unit cube
    cubes = [(path, dims, Gf.Matrix4d().SetTranslate(Gf.Vec3d(2.0 * i, -0.5, -0.5))) for i in range(120)]
    stage = stage_with_volumes(tmp_path, cubes, eye=(-10.0, 0.0, 0.0), target=(1.0, 0.0, 0.0), res=(5, 5),
                               focal=50.0, aperture=0.01)
    scene = scene_index.read_scene(stage, 1)
    aovs = registry.load("volume", "delegate").render(scene, {"step": 0.25})
    assert abs(float(aovs["alpha"][2, 2]) - (1.0 - math.exp(-120 * 0.02))) < 2e-3
