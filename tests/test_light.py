"""The reference's light against closed forms: UsdLux units, the phase
function, slabs under the sun and under the dome, their shadows on the ground,
partial segments. Every expected value is computed here from the physics
(quadrature of the formulas), not from the renderer's code."""
import math

import numpy as np
import pytest
from pxr import Gf, Usd, UsdLux
from scipy import integrate

from sylva import registry
from sylva.scene import scene_index
from sylva.kernels.volume import phase
from helpers_stages import box_asset, stage_with_volumes

volume = registry.load("volume", "delegate")


def _render(stage, **settings):
    return volume.render(scene_index.read_scene(stage, 0), settings)


def _slab(tmp_path, gamma=1.0, color=(0.6, 0.6, 0.6), n=(81, 81, 5), spacing=0.25, name="slab"):
    """A uniform slab of density 1: 20 x 20 x 1 world units from the origin."""
    d = np.ones(n, np.float32)
    path, dims = box_asset(tmp_path, name=name, density=d, color=color, spacing=spacing)
    return path, dims


def _e_n(n, x):
    """Exponential integral E_n(x) = int_0^1 mu^(n-2) exp(-x / mu) dmu, by quadrature."""
    return integrate.quad(lambda mu: mu ** (n - 2) * math.exp(-x / mu) if mu > 0 else 0.0, 0.0, 1.0,
                          epsabs=1e-12)[0]


# --- units ---------------------------------------------------------------------

_STAGES = []


def _distant(**attrs):
    stage = Usd.Stage.CreateInMemory()
    _STAGES.append(stage)                 # the light's prim lives as long as its stage
    light = UsdLux.DistantLight.Define(stage, "/Sun")
    for name, value in attrs.items():
        light.GetPrim().GetAttribute(f"inputs:{name}").Set(Gf.Vec3f(*value) if name == "color" else value)
    return light


def test_distant_light_units_follow_usdlux():
    # normalised: the intensity is the irradiance, times 2^exposure and colour
    e = scene_index.sun_irradiance(_distant(intensity=3.0, exposure=2.0, normalize=True, color=(1, 0.5, 0.25)), 0)
    np.testing.assert_allclose(e, [12.0, 6.0, 3.0], rtol=1e-6)
    # not normalised: a disc of radiance `intensity` and angular diameter `angle`
    # gives the irradiance of its solid angle (integrated here over the cap)
    for angle in (0.53, 10.0, 90.0):
        half = math.radians(angle) / 2
        omega = integrate.quad(lambda t: 2 * math.pi * math.sin(t), 0.0, half)[0]
        e = scene_index.sun_irradiance(_distant(intensity=50000.0, angle=angle), 0)
        np.testing.assert_allclose(e, 50000.0 * omega, rtol=1e-5)
    # an angle of 0 has no disc: the intensity is taken as the irradiance
    np.testing.assert_allclose(scene_index.sun_irradiance(_distant(intensity=2.0, angle=0.0), 0), 2.0)
    # a colour temperature of 6500 K is close to white, 3000 K is warm
    warm = scene_index.sun_irradiance(_distant(intensity=1.0, normalize=True, enableColorTemperature=True,
                                               colorTemperature=3000.0), 0)
    assert warm[0] > warm[1] > warm[2]


def test_phase_functions_integrate_to_one_over_the_sphere():
    for shading, g in ((0, 0.0), (1, 0.0), (1, 0.5), (1, -0.3), (1, 0.85)):
        total = 2 * math.pi * integrate.quad(lambda mu: phase(shading, g, mu), -1.0, 1.0, epsabs=1e-10)[0]
        assert total == pytest.approx(1.0, abs=1e-6), (shading, g)
    assert phase(0, 0.0, 0.3) == pytest.approx(1 / (4 * math.pi))
    # Henyey-Greenstein's mean cosine is g
    g = 0.6
    mean = 2 * math.pi * integrate.quad(lambda mu: mu * phase(1, g, mu), -1.0, 1.0)[0]
    assert mean == pytest.approx(g, abs=1e-6)


# --- slabs under the sun --------------------------------------------------------

@pytest.mark.parametrize("g", [0.0, 0.5, -0.4])
def test_slab_under_the_sun_has_the_single_scattering_closed_form(tmp_path, g):
    # a slab of extinction sigma and thickness H, sun at cosine mu0, camera at mu:
    # B = c E p(theta) mu0 / (mu0 + mu) (1 - exp(-sigma H (1/mu0 + 1/mu)))
    # with ground beside it (albedo 1) at a E mu0 / pi: one sun for both
    gamma, c = 0.8, 0.6
    path, dims = _slab(tmp_path, gamma, (c, c, c))
    sun = np.array([0.3, -0.2, 0.9])
    sun /= np.linalg.norm(sun)
    eye, target = np.array([10.0, 4.0, 25.0]), np.array([10.0, 10.0, 1.0])
    lift = Gf.Matrix4d(1.0).SetTranslate((0.0, 0.0, 2.0))
    stage = stage_with_volumes(tmp_path, [(path, dims, lift)], eye=tuple(eye), target=tuple(target),
                               sun=tuple(sun), sun_intensity=2.0, gamma=gamma, ground=True, res=(9, 9),
                               focal=50.0, aperture=2.0)
    prim = stage.GetPrimAtPath("/World/V0")
    prim.GetAttribute("sylva:shading").Set("henyeyGreenstein" if g else "isotropic")
    prim.GetAttribute("sylva:anisotropy").Set(g)
    out = _render(stage)
    d = (target - eye) / np.linalg.norm(target - eye)
    mu, mu0 = -d[2], sun[2]
    p = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * (d @ sun)) ** 1.5)
    closed = c * 2.0 * p * mu0 / (mu0 + mu) * (1 - math.exp(-gamma * 1.0 * (1 / mu0 + 1 / mu)))
    # behind it the ground (albedo 1) in the slab's shadow, seen through the slab
    ground = 2.0 * mu0 / math.pi * math.exp(-gamma / mu0)
    closed += math.exp(-gamma / mu) * ground
    assert out["color"][4, 4, 0] == pytest.approx(closed, rel=5e-3)


def test_ground_in_a_slabs_shadow_integrates_the_shadow_ray(tmp_path):
    # ground under a wide slab at height 2, sun at mu0: E mu0 / pi exp(-tau0 / mu0),
    # and beside the slab's shadow E mu0 / pi; one image holds both
    gamma = 1.3
    path, dims = _slab(tmp_path, gamma)
    sun = np.array([0.0, 0.5, 0.8])
    sun /= np.linalg.norm(sun)
    lift = Gf.Matrix4d(1.0).SetTranslate((0.0, 0.0, 2.0))
    # a low camera under the slab's edge looks at the ground under its middle
    stage = stage_with_volumes(tmp_path, [(path, dims, lift)], eye=(10.0, 10.0, 1.0), target=(10.0, 10.6, 0.0),
                               sun=tuple(sun), sun_intensity=1.0, gamma=gamma, ground=True, res=(9, 9),
                               focal=50.0, aperture=1.0)
    out = _render(stage)
    mu0 = sun[2]
    closed = mu0 / math.pi * math.exp(-gamma * 1.0 / mu0)
    assert out["color"][4, 4, 0] == pytest.approx(closed, rel=5e-3)


# --- the dome --------------------------------------------------------------------

def _dome_slab(tmp_path, n_z, spacing, mean=False, **settings):
    gamma, c, L = 1.0, 0.7, 0.5
    n = (int(round(20 / spacing)) + 1, int(round(20 / spacing)) + 1, n_z)
    path, dims = box_asset(tmp_path, name=f"slab{n_z}", density=np.ones(n, np.float32), color=(c, c, c),
                           spacing=spacing)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(10.0, 10.0001, 30.0), target=(10.0, 10.0, 0.0),
                               sun=(0.0, 0.0, 1.0), sun_intensity=0.0, sky=(L, L, L), gamma=gamma, res=(9, 9),
                               focal=50.0, aperture=0.5)
    color = _render(stage, **settings)["color"]
    return float(color[..., 0].mean()) if mean else color[4, 4, 0]


def test_slab_under_the_dome_sees_the_sky_through_every_direction(tmp_path):
    # a slab alone under a constant dome L (no ground), seen from straight above:
    # the dome light at depth z is L s0(z), s0 = (E2(sigma z) + E2(sigma (H - z))) / 2,
    # and B = int_0^H c L s0(z) sigma exp(-sigma z) dz + L exp(-sigma H) (mu = 1)
    gamma, c, L, H = 1.0, 0.7, 0.5, 1.0
    sigma = gamma

    def s0(z):
        return 0.5 * (_e_n(2, sigma * z) + _e_n(2, sigma * (H - z)))

    closed = integrate.quad(lambda z: c * L * s0(z) * sigma * math.exp(-sigma * z), 0.0, H, epsabs=1e-10)[0]
    closed += L * math.exp(-sigma * H)          # the dome behind, through the slab
    grid = {"sky_shadows": "grid"}
    coarse = _dome_slab(tmp_path, 5, 0.25, sky_directions=512, **grid)
    fine = _dome_slab(tmp_path, 9, 0.125, sky_directions=512, **grid)
    # what is left of the grid is the interpolation of the dome's light between
    # voxel points (s0 has an infinite slope at the surface): it shrinks with the grid
    assert abs(coarse / closed - 1) < 0.02      # measured 0.0154 (linear between points)
    assert abs(fine / closed - 1) < 0.006
    assert abs(fine - closed) < 0.45 * abs(coarse - closed)
    assert _dome_slab(tmp_path, 5, 0.25, **grid) == pytest.approx(coarse, rel=5e-3)     # 64 directions suffice
    # the default (hybrid: the samples the camera sees sum 16 turned directions
    # themselves) has no interpolation left: on the coarse grid, the image's mean
    # (every pixel looks straight down; the turned sums' error averages out)
    assert abs(_dome_slab(tmp_path, 5, 0.25, mean=True) / closed - 1) < 0.004
    # the old model (the zenith's transmittance alone, 1 at the top) is far brighter
    zenith_only = c * L * (1 - math.exp(-sigma * H)) + L * math.exp(-sigma * H)
    assert closed < 0.9 * zenith_only


@pytest.mark.parametrize("mode,k,tol", [("grid", 256, 1e-2), ("hybrid", 256, 1e-2), ("hybrid", 16, 1e-2)])
def test_ground_under_a_slab_sees_the_dome_through_it(tmp_path, mode, k, tol):
    # grid: the ground's sky map; hybrid: the point seen by the camera sums its
    # own k directions (turned and jittered per sample: 16 are enough over a
    # pixel's 16 rays)
    # ground under a wide slab of optical depth tau0, constant dome L:
    # cosine-weighted visibility 2 int_0^1 mu exp(-tau0 / mu) dmu = 2 E3(tau0)
    # for the part of the sky the slab covers (all but a thin rim at the horizon)
    gamma, L = 0.9, 0.4
    path, dims = box_asset(tmp_path, name="wide", density=np.ones((161, 161, 5), np.float32), spacing=0.25)
    lift = Gf.Matrix4d(1.0).SetTranslate((-10.0, -10.0, 0.5))   # 40 x 40 at z 0.5 .. 1.5
    stage = stage_with_volumes(tmp_path, [(path, dims, lift)], eye=(10.0, 10.0, 0.3), target=(10.0, 10.5, 0.0),
                               sun=(0.0, 0.0, 1.0), sun_intensity=0.0, sky=(L, L, L), gamma=gamma, ground=True,
                               res=(9, 9), focal=50.0, aperture=0.5)
    out = _render(stage, surface_directions=k, map_directions=k, surface_step=4.0, sky_shadows=mode, subsamples=4)
    tau0 = gamma * 1.0
    # the slab reaches 30 units from the point at height >= 0.5: directions below
    # atan(0.5 / 30) see past it (their cosine weight is sin^2 of that, 3e-4)
    rim = math.sin(math.atan(0.5 / 30.0)) ** 2
    closed = L * (2 * _e_n(3, tau0) * (1 - rim) + rim)
    assert out["color"][4, 4, 0] == pytest.approx(closed, rel=tol)


def _grove_visibility(p, boxes, gamma, n=700):
    """Brute force: the cosine-weighted dome visibility of ground point p under
    boxes of uniform density (optical depth gamma x chord, by the slab method),
    over n x n stratified directions (uniform in sin^2 of the zenith angle)."""
    u = (np.arange(n) + 0.5) / n
    a, b = np.meshgrid(u, u, indexing="ij")
    s, c, phi = np.sqrt(a.ravel()), np.sqrt(1.0 - a.ravel()), 2.0 * np.pi * b.ravel()
    d = np.stack([s * np.cos(phi), s * np.sin(phi), c], 1)
    tau = np.zeros(len(d))
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1, t2 = (lo - p) / d, (hi - p) / d
            near, far = np.nanmax(np.minimum(t1, t2), 1), np.nanmin(np.maximum(t1, t2), 1)
            tau += gamma * np.clip(far - np.maximum(near, 0.0), 0.0, None)
    return float(np.exp(-tau).mean())


@pytest.mark.parametrize("settings,rms_max", [({}, 0.011), ({"map_directions": 2048, "surface_step": 1.0}, 0.004)])
def test_ground_sky_map_in_a_grove_matches_a_brute_force(tmp_path, settings, rms_max):
    # The ground's sky map (read by every grid-mode surface: the preview, the
    # bake, the impostor's ground) between 16 posts of 0.5 x 0.5 x 4, against the
    # brute-force visibility. A fixed set of too few directions sees the posts
    # as a pattern of hits and misses. Measured rms / max: 0.0139 / 0.0269 at the
    # old 64 directions and 2 voxels; 0.0088 / 0.0173 at the defaults (256, 3);
    # 0.0023 / 0.0054 at 2048 and 1 voxel.
    gamma, L = 3.0, 0.5
    path, dims = box_asset(tmp_path, name="post", density=np.ones((3, 3, 17), np.float32), spacing=0.25)
    corners = [(-3.0 + 2.0 * i + 0.3 * (j % 2), -3.0 + 2.0 * j, 0.25 * ((i + j) % 3)) for i in range(4) for j in range(4)]
    boxes = [(np.array(c), np.array(c) + [0.5, 0.5, 4.0]) for c in corners]
    vols = [(path, dims, Gf.Matrix4d(1.0).SetTranslate(c)) for c in corners]
    rng = np.random.default_rng(3)
    points = []
    while len(points) < 8:
        x, y = rng.uniform(-3.0, 3.5, 2)
        if all(not (lo[0] - 0.2 < x < hi[0] + 0.2 and lo[1] - 0.2 < y < hi[1] + 0.2) for lo, hi in boxes):
            points.append((float(x), float(y)))
    errors = []
    for x, y in points:
        stage = stage_with_volumes(tmp_path, vols, eye=(x, y - 0.5, 10.0), target=(x, y, 0.0), sun_intensity=0.0,
                                   sky=(L, L, L), gamma=gamma, ground=True, res=(9, 9), aperture=0.05)
        got = _render(stage, sky_shadows="grid", **settings)["color"][4, 4, 0] / L
        errors.append(got - _grove_visibility(np.array([x, y, 0.0]), boxes, gamma))
    assert float(np.sqrt(np.mean(np.square(errors)))) < rms_max, errors


def test_ground_and_dome_without_trees_is_albedo_times_radiance(tmp_path):
    stage = stage_with_volumes(tmp_path, [], eye=(0.0, -5.0, 3.0), target=(0.0, 0.0, 0.0), sun=(0, 0, 1),
                               sun_intensity=0.0, sky=(0.3, 0.4, 0.5), ground=True, res=(9, 9))
    out = _render(stage)
    np.testing.assert_allclose(out["color"][4, 4], [0.3, 0.4, 0.5], rtol=1e-6)


# --- partial segments -------------------------------------------------------------

def test_boxes_the_step_does_not_divide_have_exact_opacity(tmp_path):
    # a box of side 2 at an offset, the step 0.37 voxels, and a second box that
    # overlaps part of the first along the ray: tau = gamma (L1 + L2) exactly
    path, dims = box_asset(tmp_path)                      # density 1 over [0, 2]^3
    gamma = 0.45
    a = Gf.Matrix4d(1.0).SetTranslate((0.13, 0.07, 0.31))
    b = Gf.Matrix4d(1.0).SetTranslate((0.13, 0.07, 1.56))   # overlaps the first over 0.75 in z
    one = stage_with_volumes(tmp_path, [(path, dims, a)], eye=(1.13, 1.07, 40.0), target=(1.13, 1.07, 0.0),
                             gamma=gamma, sun=(0, 0, -1), res=(9, 9), aperture=0.2)
    two = stage_with_volumes(tmp_path, [(path, dims, a), (path, dims, b)], eye=(1.13, 1.07, 40.0),
                             target=(1.13, 1.07, 0.0), gamma=gamma, sun=(0, 0, -1), res=(9, 9), aperture=0.2)
    for step in (0.37, 0.5, 1.3):
        assert _render(one, step=step)["alpha"][4, 4] == pytest.approx(1 - math.exp(-gamma * 2.0), abs=2e-6)
        assert _render(two, step=step)["alpha"][4, 4] == pytest.approx(1 - math.exp(-gamma * 4.0), abs=2e-6)


# --- shadow rays: the exact integral of the trilinear field -------------------

def _brute_tau(density, g0, gd, t0, t1, n=200_000):
    """Optical depth along g0 + t gd by a fine midpoint rule over scipy's own
    trilinear interpolation (independent of the kernel's cell walk)."""
    from scipy.interpolate import RegularGridInterpolator
    f = RegularGridInterpolator([np.arange(s, dtype=float) for s in density.shape], density.astype(float),
                                method="linear")
    t = t0 + (np.arange(n) + 0.5) * (t1 - t0) / n
    pts = np.clip(g0[None, :] + t[:, None] * gd[None, :], 0, np.array(density.shape) - 1)
    return f(pts).sum() * (t1 - t0) / n


@pytest.mark.parametrize("skip", [False, True])
def test_shadow_ray_integrates_the_trilinear_field_exactly(skip):
    """light_step 0: the cell walk gives the trilinear field's integral along
    any segment, with rays along axes, through edges and corners, starting and
    ending inside cells and on faces, and through empty blocks."""
    from sylva.kernels.volume import TAU_OPAQUE, march_density
    from sylva.method.packing import occupancy
    rng = np.random.default_rng(7)
    n = (13, 9, 11)
    d = (rng.random(n) ** 3 * 4).astype(np.float32)
    d[:, :, :5] = 0.0                                     # a band of empty occupancy blocks
    occ = occupancy(d)
    hi = np.array(n, float) - 1
    cases = [(np.array([0.0, 4.0, 5.0]), np.array([1.0, 0.0, 0.0]), 0.0, 12.0),       # along x, on lattice lines
             (np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]), 0.0, 8.0),        # the cells' diagonal
             (np.array([3.0, 2.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.0, 9.0)]        # along z on a corner line
    for _ in range(40):
        a, b = rng.random(3) * hi, rng.random(3) * hi
        gd = b - a
        cases.append((a, gd, 0.0, 1.0))
        s0, s1 = sorted(rng.random(2))
        cases.append((a, gd, s0, s1))
    for g0, gd, t0, t1 in cases:
        want = _brute_tau(d, g0, gd, t0, t1) * 1.7
        got, cells = march_density(d.ravel(), 0, n[0], n[1], n[2], *g0, *gd, t0, t1, 0.0, skip,
                                   occ.ravel(), 0, occ.shape[1], occ.shape[2], 1.7, 0.0)
        assert cells > 0 or want == 0
        if skip and want > TAU_OPAQUE:
            assert got > TAU_OPAQUE, (g0, gd, t0, t1)      # stopped once no light gets through
        else:
            assert got == pytest.approx(want, rel=2e-5, abs=1e-7), (g0, gd, t0, t1)


def test_shadow_ray_steps_converge_to_the_exact_integral():
    """A stepped shadow ray (light_step > 0) approaches the exact one as O(dt^2)."""
    from sylva.kernels.volume import march_density
    rng = np.random.default_rng(3)
    n = (10, 10, 10)
    d = (rng.random(n) * 3).astype(np.float32)
    occ = np.zeros(1, np.float32)
    g0, gd = np.array([0.2, 0.3, 0.1]), np.array([8.6, 7.1, 8.6])
    exact, _ = march_density(d.ravel(), 0, *n, *g0, *gd, 0.0, 1.0, 0.0, False, occ, 0, 1, 1, 1.0, 0.0)
    assert exact == pytest.approx(_brute_tau(d, g0, gd, 0.0, 1.0), rel=2e-5)
    errs = [abs(march_density(d.ravel(), 0, *n, *g0, *gd, 0.0, 1.0, dt, False, occ, 0, 1, 1, 1.0, 0.0)[0] - exact)
            for dt in (0.02, 0.01)]
    assert errs[1] < errs[0] and errs[0] < 0.02 * exact


def test_dome_sums_turned_per_sample_average_to_the_integral(tmp_path):
    # a blob of random dense cells under the dome, over the ground: its sky and
    # the ground's around it are blocked in a pattern that few fixed directions
    # sample with a bias; the same few directions turned at random per camera
    # sample must average, over a pixel's samples, to the integral (brute
    # force: 1024 directions)
    rng = np.random.default_rng(3)
    d = (rng.random((20, 20, 20)) > 0.6).astype(np.float32) * 0.75
    d[0] = d[-1] = d[:, 0] = d[:, -1] = d[:, :, 0] = d[:, :, -1] = 0
    path, dims = box_asset(tmp_path, name="blob", density=d, color=(0.8, 0.8, 0.8), spacing=0.25)
    view = dict(eye=(12.0, -9.0, 7.5), target=(2.5, 2.5, 1.5), sun_intensity=0.0, sky=(1.0, 1.0, 1.0),
                res=(32, 32), focal=50.0, aperture=30.0)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], ground=True, **view)
    # which pixels are tree: the blob's opacity without the (opaque) ground
    alpha = volume.render(scene_index.read_scene(stage_with_volumes(tmp_path, [(path, dims, None)], **view), 0),
                          {"sky_shadows": "grid"})["alpha"]

    def dome(k, rotate):
        out = _render(stage, sky_shadows="exact", sky_exact_directions=k, surface_directions=k, sky_rotate=rotate,
                      subsamples=2)
        return out["color"][..., 0].astype(np.float64)

    brute = dome(1024, False)
    fixed = dome(8, False)
    turned = dome(8, True)
    ground = alpha < 1e-4
    shaded = ground & (brute < 0.97 * brute[ground].max())     # the ground whose sky the blob hides
    # (mask, pixels at least, fixed directions' bias at least: the scene defeats them)
    for m, least, defeated in ((alpha > 0.2, 200, 0.01), (shaded, 100, 0.004)):
        assert m.sum() > least
        mean = brute[m].mean()
        bias_fixed = abs((fixed[m] - brute[m]).mean()) / mean
        bias = abs((turned[m] - brute[m]).mean()) / mean
        rmse_fixed = np.sqrt(((fixed[m] - brute[m]) ** 2).mean()) / mean
        rmse = np.sqrt(((turned[m] - brute[m]) ** 2).mean()) / mean
        assert bias_fixed > defeated                  # measured 0.022 (trees), 0.0052 (ground)
        assert bias < 0.003                           # measured 0.0006, 0.0009
        assert rmse < 0.75 * rmse_fixed               # measured 0.37x, 0.58x
    np.testing.assert_array_equal(dome(8, True), turned)     # the same on every run


def test_hybrid_dome_threshold_is_its_own(tmp_path):
    # sky_exact_above decides which samples sum their own dome, apart from the
    # sun's exact_above: never (above 1) is the stored light everywhere, -1 is
    # every sample (= exact); and sky_exact_directions, not the stored light's
    # sky_directions, is what such a sample sums
    rng = np.random.default_rng(5)
    d = (rng.random((12, 12, 12)) > 0.5).astype(np.float32)
    d[0] = d[-1] = d[:, 0] = d[:, -1] = d[:, :, 0] = d[:, :, -1] = 0
    path, dims = box_asset(tmp_path, name="blob", density=d, spacing=0.25)
    stage = stage_with_volumes(tmp_path, [(path, dims, None)], eye=(8.0, -6.0, 5.0), target=(1.5, 1.5, 1.5),
                               sun=(0.3, 0.2, 1.0), sky=(0.5, 0.5, 0.5), ground=True, res=(16, 16), focal=50.0,
                               aperture=20.0)
    sun_exact = dict(sun_shadows="hybrid", exact_above=0.01)
    grid = _render(stage, sky_shadows="grid", **sun_exact)["color"]
    exact = _render(stage, sky_shadows="exact", sky_exact_directions=16, **sun_exact)["color"]
    never = _render(stage, sky_shadows="hybrid", sky_exact_above=2.0, sky_exact_directions=16, **sun_exact)["color"]
    always = _render(stage, sky_shadows="hybrid", sky_exact_above=-1.0, sky_exact_directions=16, **sun_exact)["color"]
    np.testing.assert_array_equal(never, grid)
    np.testing.assert_array_equal(always, exact)
    assert np.abs(exact - grid).max() > 1e-3          # the two are told apart
    more = _render(stage, sky_shadows="exact", sky_exact_directions=64, sky_directions=16, **sun_exact)["color"]
    assert np.abs(more - exact).max() > 1e-4
    # grid and hybrid store the same light: a job switching between them keeps it
    from sylva.cache import Cache

    cache = Cache()
    scene = scene_index.read_scene(stage, 0)
    volume.render(scene, {"sky_shadows": "grid"}, cache=cache)
    (stored, _), = cache.values("light")              # the light pool
    volume.render(scene, {"sky_shadows": "hybrid", "sun_shadows": "grid"}, cache=cache)
    assert cache.values("light")[0][0] is stored
