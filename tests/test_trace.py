"""kernels/trace: the tile driver and surface shader the render kernels share,
driven by a kernel written only against its contract (an absorbing, glowing
sphere over a ground square under an occluder), against closed forms.

The scene, an orthographic camera looking straight down from z = 10 over a
window [-2, 2]^2 (16 x 16 pixels 0.25 wide): the ground is the square [-1.15, 1.15]^2 at z = 0 (albedo
0.6, 0.5, 0.4), lit by a sun of irradiance (3, 2, 1) from direction (0, 0.6,
0.8) and a dome of radiance (0.2, 0.3, 0.4); a horizontal occluder at z = 2
over x < 0 shadows it from the sun (the shadow ray from a ground point (x, y)
meets z = 2 at y + 1.5), but no camera ray sees it. A sphere of radius 0.5
at (0, 0, 1), density sigma, glows with radiance c: along a vertical ray at
distance d from its axis, T = exp(-2 sigma sqrt(R^2 - d^2)) and it adds
(1 - T) c. The kernel's surface light says the trees pass half the sun
(where the sun reaches the surface), the sky visibility is (0.9, 0.8, 0.7)
and the local lights add (0.01, 0.02, 0.03).
"""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from sylva.kernels.camera import MAX_ANISOTROPY, Camera, Film, Lights, tile_count
from sylva.kernels.trace import trace_tile

W = H = 16
HALF = 1.15      # the ground's edge crosses pixel column 12 ([1.0, 1.25]) between its 2 x 2 rays
SUN = np.array([0.0, 0.6, 0.8])
SUN_IRR = np.array([3.0, 2.0, 1.0])
SKY = np.array([0.2, 0.3, 0.4])
BG = np.array([0.05, 0.06, 0.07])
ALBEDO = np.array([0.6, 0.5, 0.4])
VIS = np.array([0.9, 0.8, 0.7])
LOCAL = np.array([0.01, 0.02, 0.03])
GLOW = np.array([0.5, 0.25, 0.125])
R, CZ = 0.5, 1.0


@numba.njit(inline="always")
def _sphere_ray(scene, r, row, col, sub, ox, oy, oz, dx, dy, dz, cos_f, t_near, t_surf, tri):
    sigma, glow = scene
    # ray-sphere: |o + t d - c|^2 = R^2
    cx, cy, cz = ox, oy, oz - CZ
    b = cx * dx + cy * dy + cz * dz
    disc = b * b - (cx * cx + cy * cy + cz * cz) + R * R
    T, lr, lg, lb, za, zw = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if disc > 0.0:
        t0 = -b - math.sqrt(disc)
        T = math.exp(-sigma * 2.0 * math.sqrt(disc))
        a = 1.0 - T
        lr, lg, lb = a * glow[0], a * glow[1], a * glow[2]
        za, zw = a * t0 * cos_f, a
    return T, lr, lg, lb, za, zw, 0.0, 0.0, 0.0, tri, 1, False


@numba.njit(inline="always")
def _half_sun(lit, sun_open, hx, hy, hz, px, py, pz, nx, ny, nz, tri, foot, T, row, col, sub):
    vis, local, poison = lit
    if poison:           # shading a surface the trees hide is a defect: make it show
        return np.nan, np.nan, np.nan, np.nan, np.nan, np.nan, np.nan, 0
    return (0.5 if sun_open else 0.0), vis[0], vis[1], vis[2], local[0], local[1], local[2], 1


@numba.njit
def _render(camera, ss, hide_t, scene, lit, ground, lights, film, dome_share):
    samples = 0
    for tile in range(tile_count(film.rgb.shape[0], camera.width)):
        s, over = trace_tile(tile, camera, 0, ss, hide_t, _sphere_ray, scene, _half_sun, lit, ground, lights, film,
                             dome_share)
        samples += s
    return samples


def _quad(x0, x1, y0, y1, z):
    a, b, c, d = (x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)
    return [[a, b, c], [a, c, d]]


def _run(sigma=2.0, ss=1, deep_cap=0, hide_t=1e-5, poison=False):
    to_world = np.eye(4)
    to_world[2, 3] = 10.0
    camera = Camera(to_world, True, 1.0, 4.0, 4.0, 0.0, 0.0, 0.1, 100.0, W, H)
    tris = np.array(_quad(-HALF, HALF, -HALF, HALF, 0.0), np.float64)
    shadow = np.concatenate([tris, np.array(_quad(-3.0, 0.0, -3.0, 3.0, 2.0), np.float64)])
    ground = (tris, shadow, np.zeros(2, np.int64), ALBEDO[None, :].copy())
    e3 = np.zeros((1, 1, 3), np.float32)
    lights = Lights(SUN / np.linalg.norm(SUN), SUN_IRR, SKY, BG, False, False, np.eye(3), e3, e3, e3,
                    np.zeros((0, 11)), np.zeros((0, 11)), np.zeros(3), 0)
    film = Film(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.float32), np.zeros((H, W), np.float32),
                deep_cap, np.zeros((H, W, max(deep_cap, 1), 6), np.float32), np.zeros((H, W), np.int32))
    samples = _render(camera, ss, hide_t, (sigma, GLOW), (VIS, LOCAL, poison), ground, lights, film,
                      np.zeros((0, 0, 3)))
    return film, samples


def _expected(x, y, sigma):
    """Colour, alpha and camera depth of a vertical ray at (x, y): the closed form."""
    d2 = x * x + y * y
    T, glow, za, zw = 1.0, np.zeros(3), 0.0, 0.0
    if d2 < R * R:
        h = math.sqrt(R * R - d2)
        T = math.exp(-2.0 * sigma * h)
        glow = (1.0 - T) * GLOW
        za, zw = (1.0 - T) * (10.0 - CZ - h), 1.0 - T
    if abs(x) <= HALF and abs(y) <= HALF:
        sun_sees = x >= 0.0 or abs(y + 1.5) > 3.0
        ndl = SUN[2] / np.linalg.norm(SUN)
        ground = ALBEDO * (SUN_IRR * ndl * (0.5 if sun_sees else 0.0) / math.pi + SKY * VIS + LOCAL)
        return glow + T * ground, 1.0, (za + T * 10.0) / (zw + T), ground
    return glow + T * BG, 1.0 - T, (za / zw if zw > 0 else np.inf), None


def _centre(i):
    return -2.0 + 4.0 * (i + 0.5) / W


def test_a_kernel_written_to_the_contract_renders_its_closed_form():
    film, samples = _run()
    sun_and_shade = set()
    for row in range(H):
        for col in range(W):
            x, y = _centre(col), -_centre(row)          # row 0 at the top: +y
            rgb, a, z, ground = _expected(x, y, 2.0)
            np.testing.assert_allclose(film.rgb[row, col], rgb, rtol=1e-5, atol=1e-7, err_msg=(row, col))
            assert film.alpha[row, col] == pytest.approx(a, rel=1e-6), (row, col)
            assert film.depth[row, col] == pytest.approx(z, rel=1e-5), (row, col)
            if ground is not None:
                sun_and_shade.add(x >= 0.0)
    assert sun_and_shade == {True, False}        # the occluder's shadow and the open sun both seen
    # one sample a ray from the kernel, one a surface from the surface light
    assert samples == W * H + int(np.sum([abs(_centre(c)) <= HALF for c in range(W)]) ** 2)


def _rays(row, col, ss=2):
    return [(-2.0 + 4.0 * (col + (sx + 0.5) / ss) / W, 2.0 - 4.0 * (row + (sy + 0.5) / ss) / H)
            for sy in range(ss) for sx in range(ss)]


def test_subsamples_average_a_pixel_the_ground_edge_and_the_sphere_cross():
    film1, _ = _run(ss=1)
    film2, _ = _run(ss=2)
    # x in [1.0, 1.25], y in [-0.25, 0]: two rays on the ground, two on the sky
    row, col = 8, 12
    rays = [_expected(x, y, 2.0) for x, y in _rays(row, col)]
    assert sum(r[3] is not None for r in rays) == 2
    np.testing.assert_allclose(film2.rgb[row, col], np.mean([r[0] for r in rays], axis=0), rtol=1e-5)
    assert film2.alpha[row, col] == pytest.approx(0.5)
    assert film1.alpha[row, col] == 1.0          # its centre, x = 1.125, is on the ground
    # x, y in [0.25, 0.5]: rays inside and outside the sphere's rim
    row, col = 6, 9
    rays = [_expected(x, y, 2.0) for x, y in _rays(row, col)]
    np.testing.assert_allclose(film2.rgb[row, col], np.mean([r[0] for r in rays], axis=0), rtol=1e-5)
    z = sum(r[2] for r in rays) / 4
    assert film2.depth[row, col] == pytest.approx(z, rel=1e-5)    # all four on the ground: each ray weighs 1
    assert not np.allclose(film1.rgb[row, col], film2.rgb[row, col], rtol=1e-3)


def test_a_hidden_surface_is_not_shaded_and_closes_the_pixel():
    # a dense sphere hides the ground under its centre: the surface light (poisoned) is never asked there
    film, _ = _run(sigma=40.0, hide_t=1e-5, poison=True)
    row = col = 7                               # (-0.125, 0.125): a chord of 0.94, T = exp(-37) ~ 6e-17
    assert np.isfinite(film.rgb[row, col]).all()
    np.testing.assert_allclose(film.rgb[row, col], GLOW, rtol=1e-6)
    assert film.alpha[row, col] == 1.0
    # elsewhere on the ground the poison shows: the surface is shaded where it is seen
    assert np.isnan(film.rgb[4, 4]).all()


def test_deep_pixels_are_closed_by_the_surface_or_the_sky():
    film, _ = _run(deep_cap=4)
    n, s = film.deep_n, film.deep_s
    row, col = 8, 14                            # (1.625, -0.125): the sky, light with no opacity at the far plane
    assert n[row, col] == 1 and s[row, col, 0, 3] == 0.0 and s[row, col, 0, 4] == pytest.approx(100.0)
    np.testing.assert_allclose(s[row, col, 0, :3], BG, rtol=1e-6)
    row, col = 8, 11                            # (0.875, -0.125): the ground in the sun, opaque at z = 10
    _, _, _, ground = _expected(_centre(col), -_centre(row), 2.0)
    assert n[row, col] == 1 and s[row, col, 0, 3] == 1.0
    assert s[row, col, 0, 4] == pytest.approx(10.0) and s[row, col, 0, 5] == pytest.approx(10.0)
    np.testing.assert_allclose(s[row, col, 0, :3], ground, rtol=1e-5)
    # the flat film agrees with its deep pixels
    np.testing.assert_allclose(film.rgb[row, col], ground, rtol=1e-5)


@numba.njit(inline="always")
def _foot_light(lit, sun_open, hx, hy, hz, px, py, pz, nx, ny, nz, tri, foot, T, row, col, sub):
    return 0.0, 0.0, 0.0, 0.0, foot, 0.0, 0.0, 0     # the footprint the driver gives, as the red local light


@numba.njit
def _render_foot(camera, scene, lit, ground, lights, film):
    for tile in range(tile_count(film.rgb.shape[0], camera.width)):
        trace_tile(tile, camera, 0, 1, 1e-5, _sphere_ray, scene, _foot_light, lit, ground, lights, film,
                   np.zeros((0, 0, 3)))


def test_a_surface_light_is_told_its_pixels_footprint_with_the_anisotropy_capped():
    """A perspective camera 3 units over the ground looks down at it at a slant (the
    sphere left clear): the footprint trace_tile gives the surface light (which
    picks a sky map's level) is the larger of the pixel's width across the view
    and its long side over camera.MAX_ANISOTROPY, both brute-forced from the
    ground hits of rays through the pixel's edges. The view holds pixels
    stretched less and more than MAX_ANISOTROPY, so both sides are tried."""
    eye = np.array([0.0, -10.0, 3.0])
    fwd = -eye / np.linalg.norm(eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    to_world = np.eye(4)
    to_world[:3, 0], to_world[:3, 1], to_world[:3, 2], to_world[:3, 3] = right, up, -fwd, eye
    focal, h_ap = 50.0, 18.0
    camera = Camera(to_world, False, focal, h_ap, h_ap * H / W, 0.0, 0.0, 0.1, 100.0, W, H)
    tris = np.array(_quad(-50.0, 50.0, -50.0, 50.0, 0.0), np.float64)
    ground = (tris, tris, np.zeros(2, np.int64), np.ones((1, 3)))
    e3 = np.zeros((1, 1, 3), np.float32)
    lights = Lights(SUN / np.linalg.norm(SUN), np.zeros(3), np.zeros(3), BG, False, False, np.eye(3), e3, e3, e3,
                    np.zeros((0, 11)), np.zeros((0, 11)), np.zeros(3), 0)
    film = Film(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.float32), np.zeros((H, W), np.float32),
                0, np.zeros((H, W, 1, 6), np.float32), np.zeros((H, W), np.int32))
    _render_foot(camera, (0.0, GLOW), (VIS, LOCAL, False), ground, lights, film)

    def hit(u, v):
        fx, fy = (2 * u - 1) * 0.5 * h_ap, (1 - 2 * v) * 0.5 * h_ap * H / W
        d = to_world[:3, :3] @ np.array([fx, fy, -focal])
        return eye + d * (-eye[2] / d[2])

    ratios = []
    for row in range(H):
        for col in range(W):
            u, v = (col + 0.5) / W, (row + 0.5) / H
            du = hit(u + 0.5 / W, v) - hit(u - 0.5 / W, v)
            dv = hit(u, v + 0.5 / H) - hit(u, v - 0.5 / H)
            across, long_side = np.linalg.norm(du), max(np.linalg.norm(du), np.linalg.norm(dv))
            expected = max(across, long_side / MAX_ANISOTROPY)
            assert film.rgb[row, col, 0] == pytest.approx(expected, rel=0.03), (row, col)
            ratios.append(long_side / across)
    assert min(ratios) < MAX_ANISOTROPY < max(ratios), (min(ratios), max(ratios))
