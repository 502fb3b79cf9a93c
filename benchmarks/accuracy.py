"""The reference renderer against Mitsuba 3, term by term.

For each test volume (unlike the sample's trees: a dense non-cubic hedge, a
tall narrow poplar, a sparse bare tree of thin branches, an anisotropic
Henyey-Greenstein cloud) a stage is authored and rendered by Sylva's reference
(`--method volume` at its default settings with 8x8 sub-pixel rays,
box-filtered like Mitsuba's film: at 4x4 the thin branches' sub-pixel aliasing
alone left 0.1-0.2% on the bare tree and the poplar, counted as error) and
the same model is rendered by Mitsuba 3 (volpath, max_depth 2: single
scattering, the same trilinear density grid, gamma, colour as albedo, phase,
sun irradiance, constant dome, Lambertian ground), term by term:

  sun      trees under the sun alone, no ground          (tree pixels)
  dome     trees under the dome alone, over the ground   (tree pixels)
  ground   the ground under the sun, the tree's shadow   (ground pixels)
  gdome    the ground under the dome, under the tree     (ground pixels)
  tdome    trees under a textured dome (a lat-long map whose radiance varies
           with direction and colour: Sylva reads it through a DomeLight_1
           texture, pole +Z; Mitsuba as an envmap sampled in its own layout),
           over the ground                                 (tree pixels)
  gtdome   the ground under the textured dome              (ground pixels)

Mitsuba renders each term twice with independent seeds (halves A and B); the
systematic error is what remains of Sylva's RMSE against (A + B) / 2 once
Mitsuba's own noise, |A - B| / 2, is taken out, relative to the mean. The
ground/volume ratio divides the ground's mean ratio by the trees' under the
same sun (1 when both use one sun unit).

    python benchmarks/accuracy.py [--res 96] [--spp 1024] [--volumes hedge,...]

writes benchmarks/results/accuracy.json and benchmarks/results/accuracy.png
(Sylva | Mitsuba | difference, per volume, the sun + dome image).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sylva import registry  # noqa: E402
from sylva.scene import authoring, fields, scene_index

SUN = np.array([0.55, -0.35, 0.76])          # towards the sun (normalised below)
E_SUN = np.array([3.0, 2.9, 2.7])            # irradiance
L_DOME = np.array([0.45, 0.55, 0.75])        # radiance


def sky_texture(x, y, z):
    """The textured dome's radiance towards world direction (x, y, z), z up:
    brighter and bluer overhead, warmer towards +x, a little green towards -y."""
    return np.stack([L_DOME[0] * (1 + 0.6 * z + 0.3 * x), L_DOME[1] * (1 + 0.5 * z - 0.3 * y),
                     L_DOME[2] * (1 + 0.7 * z)], axis=-1)
GROUND = np.array([0.5, 0.5, 0.5])           # albedo
SPACING = 0.1
VERTEX = False


def _noise(shape, seed, scale):
    """Smooth value noise in [0, 1]: random lattice values, upsampled trilinearly."""
    rng = np.random.default_rng(seed)
    coarse = rng.random(tuple(max(2, s // scale + 2) for s in shape))
    axes = [np.linspace(0, c - 1.001, s) for c, s in zip(coarse.shape, shape)]
    i = [np.floor(a).astype(int) for a in axes]
    f = [a - b for a, b in zip(axes, i)]
    out = np.zeros(shape)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[0] if dx else 1 - f[0])[:, None, None] * (f[1] if dy else 1 - f[1])[None, :, None]
                     * (f[2] if dz else 1 - f[2])[None, None, :])
                out += w * coarse[np.ix_(i[0] + dx, i[1] + dy, i[2] + dz)]
    return out


def _pad(d):
    """Zero the outermost points, so the grid's box edge has no density
    whichever way a renderer places its samples (points or cell centres)."""
    d = d.copy()
    d[0], d[-1], d[:, 0], d[:, -1], d[:, :, 0], d[:, :, -1] = 0, 0, 0, 0, 0, 0
    return d


def volumes():
    """name -> (density (x, y, z), colour (x, y, z, 3), gamma, shading, g)."""
    out = {}
    # a dense hedge: a rounded box, non-cubic, noisy
    n = (48, 24, 18)
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, k) for k in n], indexing="ij")
    r = (np.abs(x) ** 4 + np.abs(y) ** 4 + np.abs(z) ** 4) ** 0.25
    d = np.clip((0.9 - r) * 8, 0, 1) * (0.4 + 0.6 * _noise(n, 1, 4))
    c = np.stack([0.25 + 0.2 * _noise(n, 2, 6), 0.5 + 0.2 * _noise(n, 3, 6), 0.2 + 0.1 * _noise(n, 4, 6)], -1)
    out["hedge"] = (_pad(d), c, 12.0, "isotropic", 0.0)
    # a tall narrow poplar: an elongated ellipsoid with a trunk
    n = (16, 16, 64)
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, k) for k in n], indexing="ij")
    crown = np.clip((1 - (x ** 2 + y ** 2) / 0.7 - ((z - 0.15) / 0.85) ** 2) * 4, 0, 1) * _noise(n, 5, 3)
    trunk = ((x ** 2 + y ** 2) < 0.04) & (z < -0.5)
    d = np.maximum(crown, trunk * 3.0)
    c = np.where(trunk[..., None], [0.35, 0.25, 0.15], np.stack([0.3 + 0.2 * _noise(n, 6, 4),
                                                                   0.55 + 0.2 * _noise(n, 7, 4),
                                                                   0.25 + 0 * x], -1))
    out["poplar"] = (_pad(d), c, 6.0, "isotropic", 0.0)
    # a sparse bare tree: thin random branches, mostly empty
    n = (40, 40, 40)
    rng = np.random.default_rng(8)
    d = np.zeros(n)
    pts = [(np.array([20.0, 20.0, 2.0]), np.array([0.0, 0.0, 1.0]), 14.0)]
    for _ in range(24):
        p0, v, ln = pts[rng.integers(len(pts))]
        start = p0 + v * ln * rng.uniform(0.3, 1.0)
        v2 = v + rng.normal(0, 0.7, 3)
        v2[2] = abs(v2[2])
        v2 /= np.linalg.norm(v2)
        ln2 = ln * rng.uniform(0.5, 0.8)
        pts.append((start, v2, ln2))
    gx, gy, gz = np.meshgrid(*[np.arange(k) for k in n], indexing="ij")
    g = np.stack([gx, gy, gz], -1).astype(float)
    for p0, v, ln in pts:
        s = np.clip((g - p0) @ v, 0, ln)
        dist = np.linalg.norm(g - (p0 + s[..., None] * v), axis=-1)
        d = np.maximum(d, np.clip(1.6 - dist, 0, 1) * 2.0)
    c = np.broadcast_to([0.45, 0.35, 0.25], n + (3,)) * (0.8 + 0.4 * _noise(n, 9, 5))[..., None]
    out["bare"] = (_pad(d), c, 8.0, "isotropic", 0.0)
    # an anisotropic cloud: a soft sphere, Henyey-Greenstein g = 0.3
    n = (32, 32, 32)
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, k) for k in n], indexing="ij")
    d = np.clip(1 - (x ** 2 + y ** 2 + z ** 2), 0, 1) * (0.5 + 0.5 * _noise(n, 10, 4))
    c = np.broadcast_to([0.8, 0.8, 0.75], n + (3,)).copy()
    out["hg"] = (_pad(d), c, 5.0, "henyeyGreenstein", 0.3)
    return out


def _camera(dims, lift):
    """Eye, target, focal length and aperture framing a volume standing at z = lift."""
    ext = (np.asarray(dims) - 1) * SPACING
    centre = np.array([ext[0] / 2, ext[1] / 2, lift + ext[2] / 2])
    radius = 0.5 * np.linalg.norm(ext)
    eye = centre + np.array([-0.55, -1.0, 0.35]) / np.linalg.norm([-0.55, -1.0, 0.35]) * radius * 3.2
    return eye, centre - np.array([0, 0, radius * 0.25]), 50.0, 2 * 50.0 * math.tan(math.radians(25) / 2)


def sylva_stage(folder: Path, name, vol, term, res):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    d, c, gamma, shading, g = vol
    path = fields.write_fields(folder / f"{name}.npz", {"density": d.astype(np.float32),
                                                        "color": np.ascontiguousarray(c, np.float32)},
                               (0, 0, 0), (SPACING,) * 3)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.Xform.Define(stage, "/World")
    lift = 0.0
    ext = (np.asarray(d.shape) - 1) * SPACING
    v = authoring.define_volume_tree(stage, "/World/Tree", str(path), (np.zeros(3), ext), gamma)
    v.GetPrim().GetAttribute("sylva:shading").Set(shading)
    v.GetPrim().GetAttribute("sylva:anisotropy").Set(float(g))
    if term != "sun":
        ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
        h = 60.0
        ground.CreatePointsAttr([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)])
        ground.CreateFaceVertexCountsAttr([4])
        ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        ground.CreateDisplayColorAttr([Gf.Vec3f(*GROUND)])
    sun = UsdLux.DistantLight.Define(stage, "/Sun")
    sun.CreateNormalizeAttr(True)
    lit = term in ("sun", "ground")
    sun.CreateIntensityAttr(1.0 if lit else 0.0)
    sun.CreateColorAttr(Gf.Vec3f(*E_SUN))
    to_sun = SUN / np.linalg.norm(SUN)
    sun.AddTransformOp().Set(authoring.look_at((0, 0, 0), -to_sun).SetTranslateOnly(Gf.Vec3d(0, 0, 0)))
    if term == "tdome":
        # the OpenEXR lat-long layout, pole on +Z: map (x, y, z) is world (x, -z, y)
        h = 256
        lat = np.pi / 2 - np.pi * np.arange(h) / (h - 1)
        lon = np.pi - 2 * np.pi * np.arange(2 * h) / (2 * h - 1)
        la, lo = np.meshgrid(lat, lon, indexing="ij")
        mx, my, mz = np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)
        from sylva.io import imageio

        tex = imageio.write_exr_pixels(folder / "sky.exr", np.ascontiguousarray(sky_texture(mx, -mz, my), np.float32),
                                       ("R", "G", "B"))
        dome = UsdLux.DomeLight_1.Define(stage, "/Sky")
        dome.CreateTextureFileAttr(str(tex))
        dome.CreateTextureFormatAttr("latlong")
        dome.CreatePoleAxisAttr("Z")
    elif not lit:
        dome = UsdLux.DomeLight.Define(stage, "/Sky")
        dome.CreateColorAttr(Gf.Vec3f(*L_DOME))
    eye, target, focal, ap = _camera(d.shape, lift)
    authoring.define_camera(stage, "/Cam", {Usd.TimeCode.Default(): authoring.look_at(eye, target)},
                            focal_length=focal, horizontal_aperture=ap, vertical_aperture=ap)
    authoring.define_render_settings(stage, "/Cam", (res, res), str(folder / "out.exr"))
    return stage


def render_sylva(stage, settings):
    scene = scene_index.read_scene(stage, 1)
    delegate = registry.load("volume", "delegate")
    t0 = time.perf_counter()
    aovs = delegate.render(scene, settings)
    return aovs, time.perf_counter() - t0


def render_mitsuba(name, vol, term, res, spp, seed, variant):
    import mitsuba as mi

    mi.set_variant(variant)
    T = mi.ScalarTransform4f
    d, c, gamma, shading, g = vol
    n = np.asarray(d.shape)
    ext = (n - 1) * SPACING
    # Mitsuba's grid values sit at cell centres of its box: a box half a voxel
    # wider than the points' span puts value i at i * SPACING, as in Sylva
    lo, hi = (-0.5 * SPACING * np.ones(3), ext + 0.5 * SPACING) if not VERTEX else (np.zeros(3), ext)
    box = T().translate(((lo + hi) / 2).tolist()).scale(((hi - lo) / 2).tolist())
    grid_to_world = T().translate(lo.tolist()).scale((hi - lo).tolist())
    dens = mi.VolumeGrid(np.ascontiguousarray(np.transpose(d, (2, 1, 0))[..., None], np.float32))
    alb = mi.VolumeGrid(np.ascontiguousarray(np.transpose(c, (2, 1, 0, 3)), np.float32))
    phase = {"type": "hg", "g": float(g)} if shading == "henyeyGreenstein" else {"type": "isotropic"}
    eye, target, focal, ap = _camera(d.shape, 0.0)
    fov = math.degrees(2 * math.atan(ap / 2 / focal))
    scene = {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": fov, "fov_axis": "x",
                   "to_world": T().look_at(origin=eye.tolist(), target=target.tolist(), up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp, "seed": seed}},
        "tree": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": float(gamma), "phase": phase,
                              "sigma_t": {"type": "gridvolume", "grid": dens, "to_world": grid_to_world,
                                          "filter_type": "trilinear"},
                              "albedo": {"type": "gridvolume", "grid": alb, "to_world": grid_to_world,
                                         "filter_type": "trilinear"}}},
    }
    if term in ("sun", "ground"):
        to_sun = SUN / np.linalg.norm(SUN)
        scene["sun"] = {"type": "directional", "direction": (-to_sun).tolist(),
                        "irradiance": {"type": "rgb", "value": E_SUN.tolist()}}
    elif term == "tdome":
        # Mitsuba's envmap: pixel (i, j) looks along (sin t sin p, cos t, -sin t cos p), t = pi (i + 0.5) / H,
        # p = 2 pi (j + 0.5) / W (its to_world left the identity: these are world directions)
        h = 256
        t = np.pi * (np.arange(h) + 0.5) / h
        ph = 2 * np.pi * (np.arange(2 * h) + 0.5) / (2 * h)
        tt, pp = np.meshgrid(t, ph, indexing="ij")
        img = sky_texture(np.sin(tt) * np.sin(pp), np.cos(tt), -np.sin(tt) * np.cos(pp))
        scene["dome"] = {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(img, np.float32)), "scale": 1.0}
    else:
        scene["dome"] = {"type": "constant", "radiance": {"type": "rgb", "value": L_DOME.tolist()}}
    if term != "sun":
        scene["ground"] = {"type": "rectangle", "to_world": T().scale([60.0, 60.0, 1.0]),
                           "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": GROUND.tolist()}}}
    t0 = time.perf_counter()
    img = np.array(mi.render(mi.load_dict(scene), spp=spp, seed=seed))[..., :3]
    return img, time.perf_counter() - t0


def mitsuba_cached(cache, name, vol, term, res, spp, seed, variant):
    """render_mitsuba(), its image kept in the folder cache (None: no cache) under
    a hash of everything it depends on: the volume's arrays, the term, the film,
    the seed, Mitsuba's version and the source of what makes the image
    (render_mitsuba, the sky and the camera, the model's constants)."""
    if cache is None:
        return render_mitsuba(name, vol, term, res, spp, seed, variant)
    import hashlib
    import inspect

    import mitsuba as mi

    h = hashlib.sha256("".join(inspect.getsource(f) for f in (render_mitsuba, sky_texture, _camera)).encode())
    h.update(repr([a.tolist() for a in (SUN, E_SUN, L_DOME, GROUND)] + [SPACING, VERTEX]).encode())
    d, c, gamma, shading, g = vol
    for a in (d, c):
        h.update(np.ascontiguousarray(a, np.float32).tobytes())
    h.update(repr((gamma, shading, g, term, res, spp, seed, variant, mi.__version__)).encode())
    path = Path(cache) / f"{name}-{term}-{seed}-{h.hexdigest()[:16]}.npz"
    if path.exists():
        with np.load(path) as z:
            return z["img"], float(z["seconds"])
    img, seconds = render_mitsuba(name, vol, term, res, spp, seed, variant)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, img=img, seconds=seconds)
    tmp.replace(path)
    return img, seconds


def compare(s, a, b, mask):
    """Systematic relative RMSE (Mitsuba's noise removed) and mean ratio over mask."""
    m = 0.5 * (a + b)
    sel = mask[..., None] & np.ones(3, bool)
    err2 = np.mean((s[sel] - m[sel]) ** 2)
    noise2 = np.mean((a[sel] - b[sel]) ** 2) / 4.0
    mean = np.mean(m[sel])
    return {"rel_rmse": float(math.sqrt(max(0.0, err2 - noise2)) / mean),
            "rel_rmse_raw": float(math.sqrt(err2) / mean), "noise": float(math.sqrt(noise2) / mean),
            "mean_ratio": float(np.mean(s[sel]) / mean), "pixels": int(mask.sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--volumes", default="hedge,poplar,bare,hg")
    ap.add_argument("--variant", default="scalar_rgb",
                    help="Mitsuba variant (llvm_ad_rgb is faster where a recent libLLVM is present; here "
                         "LLVM 14/15 fail to compile its kernels)")
    ap.add_argument("--settings", default="{}", help="volume delegate settings, JSON")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "accuracy.json"))
    ap.add_argument("--mitsuba-cache", default=None, metavar="DIR",
                    help="keep Mitsuba's images here and reuse them while nothing they depend on changes "
                         "(its seconds are then those of the run that made them)")
    args = ap.parse_args(argv)
    import mitsuba as mi

    variant = args.variant
    settings = {"subsamples": 8, **json.loads(args.settings)}
    vols = volumes()
    results, pictures = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.volumes.split(","):
            vol = vols[name]
            renders = {}
            for key in ("sun", "dome", "ground", "tdome"):     # a dome render holds the ground's dome term too
                stage = sylva_stage(Path(tmp), name, vol, key, args.res)
                aovs, t_s = render_sylva(stage, settings)
                a_img, ta = mitsuba_cached(args.mitsuba_cache, name, vol, key, args.res, args.spp, 1, variant)
                b_img, tb = mitsuba_cached(args.mitsuba_cache, name, vol, key, args.res, args.spp, 2, variant)
                renders[key] = (aovs["color"].astype(np.float64), a_img, b_img, aovs["alpha"], t_s, ta + tb)
            no_tree = renders["sun"][3] < 1e-4               # rays that meet no density
            masks = {"sun": ("sun", renders["sun"][3] > 0.05), "dome": ("dome", renders["sun"][3] > 0.05),
                     "ground": ("ground", no_tree), "gdome": ("dome", no_tree),
                     "tdome": ("tdome", renders["sun"][3] > 0.05), "gtdome": ("tdome", no_tree)}
            row = {}
            for term, (key, mask) in masks.items():
                s_img, a_img, b_img, _, t_s, t_m = renders[key]
                r = compare(s_img, a_img, b_img, mask)
                r.update(sylva_seconds=round(t_s, 3), mitsuba_seconds=round(t_m, 3))
                row[term] = r
                print(f"{name:7s} {term:6s} rel RMSE {100 * r['rel_rmse']:6.2f}% "
                      f"(raw {100 * r['rel_rmse_raw']:.2f}%, noise {100 * r['noise']:.2f}%)  "
                      f"mean ratio {r['mean_ratio']:.4f}  px {r['pixels']}  "
                      f"sylva {t_s:.1f} s mitsuba {t_m:.1f} s", flush=True)
            row["ground_over_volume"] = row["ground"]["mean_ratio"] / row["sun"]["mean_ratio"]
            print(f"{name:7s} ground/volume ratio {row['ground_over_volume']:.4f}", flush=True)
            results[name] = row
            pictures.append((name, renders["ground"][0] + renders["dome"][0],
                             0.5 * (renders["ground"][1] + renders["ground"][2] + renders["dome"][1]
                                    + renders["dome"][2])))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"res": args.res, "spp": args.spp, "variant": variant, "settings": settings,
           "mitsuba": mi.__version__, "volumes": results}
    tmp_out = out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(doc, indent=1))
    tmp_out.replace(out)
    _picture(pictures, out.with_suffix(".png"))
    print(f"wrote {out}")
    return 0


def _picture(pictures, path: Path):
    """Rows of Sylva | Mitsuba | 4 x |difference|, sun + dome, tone-mapped."""
    import OpenImageIO as oiio

    rows = []
    for _, s, m in pictures:
        tm = lambda x: np.clip(x / (1 + x), 0, 1) ** (1 / 2.2)   # noqa: E731
        rows.append(np.concatenate([tm(s), tm(m), np.clip(4 * np.abs(s - m), 0, 1)], axis=1))
    img = (np.concatenate(rows, axis=0) * 255 + 0.5).astype(np.uint8)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, "uint8")
    tmp = path.with_suffix(".tmp.png")
    o = oiio.ImageOutput.create(str(tmp))
    o.open(str(tmp), spec)
    o.write_image(img)
    o.close()
    tmp.replace(path)


if __name__ == "__main__":
    raise SystemExit(main())
