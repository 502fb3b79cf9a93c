"""One speed-accuracy frontier for every method, against the converged reference.

    .venv/bin/python benchmarks/frontier.py [--stages forest,large,detailed] [--repeats 2]
                                            [--points NAME,...] [--shot-limit S] [--quick]

Every point is `sylva render` as a user runs it: one process per run, on a
stage overlay (a layer over the stage that sets its render resolution and,
for the impostors, the forest's bake grid and LOD target), so the bake, the
light and the frames are what that setting costs. Per point and stage:

- the error run: the stage's error frames (spread over the shot, with
  consecutive pairs) in one process; FLIP mean and max against the converged
  reference (`--method volume` at its defaults) of the same frames, and the
  popping on each pair: the mean absolute change from the frame before,
  the point's minus the reference's (0 when it changes exactly as the
  reference does);
- the shot run: the stage's 24 consecutive frames in one process, whole
  (`repeats` times, the points interleaved, each round in the other order).
  Seconds a frame: the median interval between consecutive frames' EXR files
  (what a frame costs once the shot is set up: its scene, light it newly
  needs, render and write). Seconds a shot end to end: the bake process
  (impostors: `sylva bake`, its own process, once per bake grid) plus the
  whole render process of the 24 frames; the 120-frame shot's adds 96 frames
  at the per-frame median. A point whose error run shows a consecutive frame
  (81 after 80) costing more than the stage's shot limit (`Stage.shot_limit`,
  or --shot-limit) seconds skips the shot run: its per-frame figure is that
  frame's interval and its shot figures are estimates (`estimated`).

The reference's noise floor: the same converged render with the dome's random
turning seeded differently (`-s sky_seed=1`) on the stage's noise frames; its
FLIP against the reference is the reference point's FLIP on the chart, and no
FLIP below it reads as error.

The headline per stage: the best non-volume point by per-frame speedup
against the volume frontier at equal FLIP (the fastest volume setting at or
below its FLIP, interpolated in log time between frontier points; a point
beyond the ladder's cheapest volume is compared with that one, flagged), the
same for the shot end to end, and the speedup over the converged reference
as a secondary column.

References are cached under benchmarks/.cache/frontier/ (not committed), keyed
by the code hash, the stage's files and the frames: a re-run renders only
what changed. Writes benchmarks/results/frontier.json (stages measured in
other runs are kept, each with its own date and commit) and frontier_<stage>.png.
A run of some points (`--points`) of a stage measured before keeps the
other points as `earlier_points`, each with the commit and date of its run;
they are listed, but neither frontier nor the headline counts them.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import sylva  # noqa: F401  (registers the schemas before pxr is used)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
CACHE = ROOT / "benchmarks" / ".cache" / "frontier"
SYLVA = Path(sys.executable).parent / "sylva"


@dataclass(frozen=True)
class Stage:
    key: str
    path: str                    # relative to the repository
    resolution: tuple[int, int]
    error_frames: tuple[float, ...]
    shot: tuple[float, float]    # the consecutive run (first, last)
    shot_frames: int             # the whole shot's length
    noise_frames: tuple[float, ...]
    what: str
    # a point whose error run shows more seconds a frame skips the shot run (--shot-limit overrides)
    shot_limit: float = 6.0


STAGES = {
    "forest": Stage("forest", "sample_stages/forest.usda", (1280, 720), (1, 40, 41, 80, 81, 120), (41, 64), 120,
                    (1, 80), "the sample forest, 128 trees of 64^3"),
    # the large and detailed forests' converged references cost 10-60 min a frame here: their error
    # frames are a subset of the shot (the first, and a consecutive pair for the popping)
    "large": Stage("large", "sample_stages/large_forest.usda", (640, 360), (1, 80, 81), (41, 64), 120,
                   (80,), "16,384 trees of 64^3"),
    # its error frames 80 and 81 pay a near tree's first volume light (17 s for a 192^3 tree, the
    # impostors' near trees too), so a limit of 6 s left cheap impostor points unshot: 40 times
    # every point but the converged reference (47.5 s)
    "detailed": Stage("detailed", "sample_stages/detailed_forest.usda", (640, 360), (1, 80, 81),
                      (41, 64), 120, (80,), "the sample forest's layout over trees of 192^3", shot_limit=40.0),
}


@dataclass(frozen=True)
class Point:
    name: str
    family: str                            # volume | impostor | auto
    settings: dict = field(default_factory=dict)     # -s KEY=VALUE
    forest: dict = field(default_factory=dict)       # sylva:forest:* authored in the overlay (the bake's grid)
    args: tuple = ()                       # more sylva render options

    @property
    def bake_key(self) -> str | None:
        """Points with the same bake share it (and its seconds)."""
        if self.family == "volume":
            return None
        extra = (self.family, dict(self.args).get("--error-budget")) if self.family == "auto" else ("impostor",)
        scale = self.settings.get("resolution_scale", 1.0)
        return json.dumps([sorted(self.forest.items()), *extra, *([scale] if scale != 1.0 else [])])

    def bake_args(self, resolution) -> list:
        """More `sylva bake` arguments: a point rendered at a fraction of the
        stage's resolution bakes for that size, as its `sylva render` does."""
        scale = float(self.settings.get("resolution_scale", 1.0))
        if scale == 1.0:
            return []
        from sylva.render.volume import scaled_size

        return ["--res", *scaled_size(*resolution, scale)]


GRID = {"sun_shadows": "grid", "sky_shadows": "grid"}
WRITE_CHEAP = (("--exr-compression", "none"), ("--no-preview", None))     # flags: a value of None
VOLUME = [
    Point("volume", "volume"),                                 # --quality final: the converged reference
    Point("volume sky grid", "volume", {"sky_shadows": "grid"}),
    Point("volume grid", "volume", GRID),
    Point("volume preview", "volume", args=(("--quality", "preview"),)),     # grid, step 1
    Point("volume grid step 2", "volume", {**GRID, "step": 2, "light_step": 2, "sky_stride": 2, "sky_directions": 16}),
    Point("volume draft", "volume", args=(("--quality", "draft"),)),         # grid step 2, 1/2 res
    Point("volume draft step 4", "volume", {"step": 4, "light_step": 4, "sky_stride": 4, "sky_directions": 8},
          args=(("--quality", "draft"),)),
    Point("volume draft 1/4 res", "volume", {"resolution_scale": 0.25}, args=(("--quality", "draft"),)),
    # frames written cheaply, as a user chasing speed asks (either method pays the same for it): a
    # 1280x720 zip EXR of float R G B A Z is about 0.3 s of CPU and its PNG 0.06 s (README, CLI)
    Point("volume draft frames uncompressed", "volume",
          args=(("--quality", "draft"), *WRITE_CHEAP)),
    Point("volume grid step 2 frames uncompressed", "volume",
          {**GRID, "step": 2, "light_step": 2, "sky_stride": 2, "sky_directions": 16}, args=WRITE_CHEAP),
    # the ground's sky map read from coarser levels far off (surface_map_pixels, as the impostors
    # read it): on the large forest the map's new texels were most of a frame's light
    Point("volume grid step 2 ground levels frames uncompressed", "volume",
          {**GRID, "step": 2, "light_step": 2, "sky_stride": 2, "sky_directions": 16, "surface_map_pixels": 2.0},
          args=WRITE_CHEAP),
    Point("volume draft ground levels frames uncompressed", "volume", {"surface_map_pixels": 2.0},
          args=(("--quality", "draft"), *WRITE_CHEAP)),
    # the ladder past the draft's FLIP (the impostors' cheaper points land there)
    Point("volume draft 1/4 res frames uncompressed", "volume", {"resolution_scale": 0.25},
          args=(("--quality", "draft"), *WRITE_CHEAP)),
]
IMPOSTOR = [
    Point("blend lod 1", "impostor", forest={"lodTarget": 1.0}),
    Point("blend lod 0.5", "impostor", forest={"lodTarget": 0.5}),
    Point("blend lod 0.25", "impostor", forest={"lodTarget": 0.25}),
    Point("blend 20 deg views", "impostor", forest={"lodTarget": 1.0, "azimuthStep": 20.0, "elevationStep": 20.0}),
    Point("blend 15 deg views", "impostor", forest={"lodTarget": 1.0, "azimuthStep": 15.0, "elevationStep": 15.0}),
    Point("blend 10 deg views", "impostor", forest={"lodTarget": 1.0, "azimuthStep": 10.0, "elevationStep": 10.0}),
    Point("blend octahedral 9", "impostor", forest={"lodTarget": 1.0, "bakeLayout": "octahedral"}),
    # the impostor budget's best row (benchmarks/impostor_budget.py): the three changes that each
    # lowered its FLIP, together
    Point("blend 7.5 deg near bilinear", "impostor", {"weights": "bilinear", "near_radii": 2.0},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
    # the same bake, each change measured apart (2026-12-24): three views (triangle) cost 3/4 of the
    # fetches and lost 0.0001 FLIP; near trees volume-rendered within 1.5 radii bought what 2 did
    Point("blend 7.5 deg near", "impostor", {"near_radii": 1.5},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
    Point("blend 7.5 deg bilinear 2 corrections", "impostor", {"weights": "bilinear", "iterations": 2},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}),
    Point("blend lod 1 frames uncompressed", "impostor", forest={"lodTarget": 1.0}, args=WRITE_CHEAP),
    Point("blend 7.5 deg near frames uncompressed", "impostor", {"near_radii": 1.5},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}, args=WRITE_CHEAP),
    # at half the width and height, as the volume's draft renders (the bake for that size too)
    Point("blend lod 1 half res frames uncompressed", "impostor", {"resolution_scale": 0.5},
          forest={"lodTarget": 1.0}, args=WRITE_CHEAP),
    Point("blend 7.5 deg near half res frames uncompressed", "impostor", {"near_radii": 1.5, "resolution_scale": 0.5},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}, args=WRITE_CHEAP),
    # the one nearest view instead of three blended (a third of the fetches; kernels/blend.view_nodes)
    Point("blend 7.5 deg near nearest frames uncompressed", "impostor", {"near_radii": 1.5, "weights": "nearest"},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}, args=WRITE_CHEAP),
    Point("blend 7.5 deg near nearest half res frames uncompressed", "impostor",
          {"near_radii": 1.5, "weights": "nearest", "resolution_scale": 0.5},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5}, args=WRITE_CHEAP),
    # tiles capped at one texel a voxel (a quarter of the bake's texels)
    Point("blend 7.5 deg near 1 texel a voxel frames uncompressed", "impostor", {"near_radii": 1.5},
          forest={"lodTarget": 1.0, "azimuthStep": 7.5, "elevationStep": 7.5, "texelsPerVoxel": 1.0},
          args=WRITE_CHEAP),
    Point("paper lod 1", "impostor", forest={"lodTarget": 1.0}, args=(("--impostor-mode", "paper"),)),
    Point("auto 0.075", "auto", forest={"lodTarget": 1.0}, args=(("--error-budget", 0.075),)),
    Point("auto 0.035", "auto", forest={"lodTarget": 1.0}, args=(("--error-budget", 0.035),)),
]
POINTS = VOLUME + IMPOSTOR
QUICK = ["volume", "volume grid", "volume preview", "volume draft", "blend lod 1", "auto 0.075"]


def say(msg: str) -> None:
    print(f"frontier: {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- stages and runs

def overlay(root: Path, stage: Stage, forest: dict) -> Path:
    """A layer over the stage: its render settings' resolution, and the forest's
    attributes (sylva:forest:<name>) for an impostor point's bake grid."""
    from pxr import Gf, Sdf, Usd

    src_path = ROOT / stage.path
    usd = Usd.Stage.Open(str(src_path))
    key = hashlib.sha256(json.dumps([stage.key, stage.resolution, sorted(forest.items())]).encode()).hexdigest()[:12]
    path = root / f"{stage.key}_{key}.usda"
    if path.exists():
        return path
    src = usd.GetRootLayer()
    layer = Sdf.Layer.CreateNew(str(path))
    for info in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "upAxis", "metersPerUnit",
                 "renderSettingsPrimPath", "defaultPrim"):
        if src.pseudoRoot.HasInfo(info):
            layer.pseudoRoot.SetInfo(info, src.pseudoRoot.GetInfo(info))
    layer.subLayerPaths.append(str(src_path))
    settings_path = usd.GetMetadata("renderSettingsPrimPath")
    if not settings_path:
        raise SystemExit(f"{stage.path}: no renderSettingsPrimPath to set the resolution on")
    spec = Sdf.CreatePrimInLayer(layer, settings_path)
    spec.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(spec, "resolution", Sdf.ValueTypeNames.Int2).default = Gf.Vec2i(*stage.resolution)
    if forest:
        prims = [p for p in usd.Traverse() if any(n.startswith("sylva:forest:") for n in p.GetPropertyNames())]
        if len(prims) != 1:
            raise SystemExit(f"{stage.path}: {len(prims)} forest prims; the overlay needs one")
        fspec = Sdf.CreatePrimInLayer(layer, prims[0].GetPath())
        fspec.specifier = Sdf.SpecifierOver
        for name, value in forest.items():
            attr = prims[0].GetAttribute(f"sylva:forest:{name}")
            tname = attr.GetTypeName() if attr else (Sdf.ValueTypeNames.Token if isinstance(value, str)
                                                     else Sdf.ValueTypeNames.Float)
            a = Sdf.AttributeSpec(fspec, f"sylva:forest:{name}", tname,
                                  variability=attr.GetVariability() if attr else Sdf.VariabilityVarying)
            a.default = value
    layer.Save()
    return path


def frames_arg(frames) -> str:
    return ",".join(f"{f:g}" for f in frames)


def run(argv: list, what: str) -> float:
    """Run a sylva command as its own process; its wall seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run([str(SYLVA), *map(str, argv)], capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise SystemExit(f"frontier: {what} failed (exit {proc.returncode}):\n{tail}")
    return seconds


def render(stage_file: Path, point: Point, frames, out: Path, bake_dir: Path | None, extra=()) -> dict:
    """One render process of a point: its wall seconds, start time and each frame's file and mtime."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    argv = ["render", stage_file, "--frames", frames_arg(frames), "-o", out / "f.####.exr", "-q",
            "--method", "volume" if point.family == "volume" else point.family]
    for key, value in point.settings.items():
        argv += ["-s", f"{key}={json.dumps(value)}"]
    for key, value in point.args:
        argv += [key] if value is None else [key, value]       # None: a flag
    if bake_dir is not None:
        argv += ["--bake-dir", bake_dir]
    argv += list(extra)
    start = time.time()
    seconds = run(argv, f"{point.name}: sylva render {frames_arg(frames)}")
    files = [out / f"f.{int(f):04d}.exr" for f in frames]
    return {"seconds": seconds, "start": start, "files": files, "mtimes": [p.stat().st_mtime for p in files]}


def header_timings(path: Path) -> dict:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    try:
        value = inp.spec().getattribute("sylva:timings")
    finally:
        inp.close()
    return json.loads(value) if value else {}


def rgb(path: Path) -> np.ndarray:
    from sylva.io import imageio

    ch = imageio.read_exr(path)[0]
    return np.stack([ch[c] for c in "RGB"], -1)


# ---------------------------------------------------------------- the reference

def code_hash() -> str:
    """The source that makes the reference's pixels: the kernels, the light (packing)
    and the volume delegate (the bake hash's sources less the bake plugin, which
    the reference never runs)."""
    from sylva.io import bakecache

    return bakecache.pixel_sources_hash(bake=False)


def stage_hash(stage: Stage) -> str:
    """The content of what the stage composes: every layer it uses and every
    file its asset-valued attributes name (the trees' fields), not the other
    stages beside it."""
    from pxr import Sdf, Usd

    usd = Usd.Stage.Open(str(ROOT / stage.path))
    files = {Path(layer.realPath) for layer in usd.GetUsedLayers() if layer.realPath}
    for prim in usd.TraverseAll():
        for attr in prim.GetAttributes():
            if attr.GetTypeName() == Sdf.ValueTypeNames.Asset:
                value = attr.Get()
                if value is not None and value.resolvedPath:
                    files.add(Path(value.resolvedPath))
    h = hashlib.sha256()
    for p in sorted(files):
        if p.is_file():
            h.update(str(p.relative_to(ROOT) if p.is_relative_to(ROOT) else p).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def reference(tmp: Path, stage: Stage, frames, seed: int) -> dict:
    """The converged reference of these frames (seed: the dome's turning), cached:
    {"files": {frame: path}, "seconds_a_frame", "process_seconds"}."""
    fields = [code_hash(), stage_hash(stage), list(stage.resolution), list(frames), seed]
    key = hashlib.sha256(json.dumps(fields).encode()).hexdigest()[:16]
    folder = CACHE / stage.key / f"ref-{seed}-{key}"
    meta = folder / "meta.json"
    if meta.exists():
        info = json.loads(meta.read_text())
        if all(Path(p).exists() for p in info["files"].values()):
            say(f"{stage.key}: reference seed {seed} from the cache ({folder})")
            return info
    point = Point("reference", "volume", {"sky_seed": seed} if seed else {})
    adopted = adopt_earlier(tmp, stage, fields, folder, point)
    if adopted is not None:
        return adopted
    say(f"{stage.key}: rendering the converged reference (seed {seed}) of frames {frames_arg(frames)}")
    part = folder.with_name(folder.name + ".part")
    r = render(overlay(tmp, stage, {}), point, frames, part, None)
    gaps = np.diff([r["start"], *r["mtimes"]])
    info = {"key": fields, "process_seconds": r["seconds"], "frame_seconds": {f"{f:g}": float(g) for f, g in zip(frames, gaps)},
            "timings": {f"{f:g}": header_timings(p) for f, p in zip(frames, r["files"])}}
    if folder.exists():
        shutil.rmtree(folder)
    part.rename(folder)
    info["files"] = {f"{f:g}": str(folder / p.name) for f, p in zip(frames, r["files"])}
    meta.write_text(json.dumps(info, indent=1))
    return info


def same_pixels(a: Path, b: Path) -> bool:
    """Two EXRs of the same channels and pixels, bit for bit (headers aside)."""
    import OpenImageIO as oiio

    x, y = oiio.ImageBuf(str(a)), oiio.ImageBuf(str(b))
    if list(x.spec().channelnames) != list(y.spec().channelnames):
        return False
    return np.array_equal(x.get_pixels(oiio.FLOAT), y.get_pixels(oiio.FLOAT), equal_nan=True)


def adopt_earlier(tmp: Path, stage: Stage, fields: list, folder: Path, point: Point) -> dict | None:
    """A reference of the same stage content, resolution, frames and seed
    cached under another code hash (fields[0]), taken for this one when the
    current code renders one of its frames bit for bit (the cheapest: its
    frames' intervals as cached): the code changed, the reference's pixels did
    not. Copied under this key with a note of what was checked; None when no
    cached reference passes (then every frame is rendered)."""
    for meta in sorted((CACHE / stage.key).glob(f"ref-{fields[-1]}-*/meta.json")):
        try:
            info = json.loads(meta.read_text())
        except (OSError, ValueError):
            continue
        if info.get("key", [None])[1:] != fields[1:] or info["key"][0] == fields[0] \
                or not all(Path(p).exists() for p in info["files"].values()):
            continue
        seconds = info.get("frame_seconds", {})
        frame = min(fields[3], key=lambda f: seconds.get(f"{f:g}", math.inf))
        say(f"{stage.key}: a reference of seed {fields[-1]} cached by other code ({meta.parent.name}): "
            f"frame {frame:g} rendered again to check it")
        r = render(overlay(tmp, stage, {}), point, [frame], tmp / f"check-{meta.parent.name}", None)
        if not same_pixels(r["files"][0], Path(info["files"][f"{frame:g}"])):
            say(f"{stage.key}: frame {frame:g} differs: not taken")
            continue
        part = folder.with_name(folder.name + ".part")
        if part.exists():
            shutil.rmtree(part)
        shutil.copytree(meta.parent, part)
        if folder.exists():
            shutil.rmtree(folder)
        part.rename(folder)
        info.update(key=fields, files={f: str(folder / Path(p).name) for f, p in info["files"].items()},
                    adopted={"from": meta.parent.name, "code": info["key"][0], "frame": frame,
                             "check_seconds": r["seconds"]})
        (folder / "meta.json").write_text(json.dumps(info, indent=1))
        say(f"{stage.key}: frame {frame:g} the same bit for bit: the reference taken ({folder})")
        return info
    return None


# ---------------------------------------------------------------- one stage

def error_run(tmp, stage, point, stage_file, bake_dir, refs) -> dict:
    from sylva.tools import metrics

    r = render(stage_file, point, stage.error_frames, tmp / "err" / point.name.replace(" ", "_").replace("/", "-"),
               bake_dir)
    rows, previous = [], None
    for f, path, t_end, t_start in zip(stage.error_frames, r["files"], r["mtimes"], [r["start"], *r["mtimes"]]):
        img, ref = rgb(path), rgb(Path(refs["files"][f"{f:g}"]))
        m = metrics.compare(img, ref)
        row = {"frame": f, "flip": m["flip"], "psnr": m["psnr"], "ssim": m["ssim"],
               "interval_seconds": t_end - t_start, "timings": header_timings(path)}
        if previous is not None and f - previous[0] == 1:
            ref_prev = rgb(Path(refs["files"][f"{previous[0]:g}"]))
            row["popping"] = float(np.abs(img - previous[1]).mean() - np.abs(ref - ref_prev).mean())
        rows.append(row)
        previous = (f, img)
    pops = [row["popping"] for row in rows if "popping" in row]
    return {"rows": rows, "process_seconds": r["seconds"], "mean_flip": float(np.mean([x["flip"] for x in rows])),
            "max_flip": float(np.max([x["flip"] for x in rows])),
            "popping": float(np.mean(pops)) if pops else None,
            "popping_abs": float(np.mean(np.abs(pops))) if pops else None,
            # frames after the first: what a frame costs once the process is set up (light made as frames ask)
            "mean_interval_seconds": float(np.mean([x["interval_seconds"] for x in rows[1:]]))}


def shot_run(tmp, stage, point, stage_file, bake_dir) -> dict:
    first, last = stage.shot
    frames = [float(f) for f in range(int(first), int(last) + 1)]
    r = render(stage_file, point, frames, tmp / "shot" / point.name.replace(" ", "_").replace("/", "-"), bake_dir)
    gaps = np.diff(r["mtimes"])
    return {"process_seconds": r["seconds"], "first_frame_seconds": r["mtimes"][0] - r["start"],
            "median_frame_seconds": float(np.median(gaps)), "mean_frame_seconds": float(np.mean(gaps))}


def measure_stage(stage: Stage, points: list[Point], repeats: int, shot_limit: float) -> dict:
    if not (ROOT / stage.path).exists() and stage.key == "detailed":
        say("building the detailed forest (sample_stages/build.py --detailed, as make sample does)")
        subprocess.run([sys.executable, str(ROOT / "sample_stages" / "build.py"), "--detailed"], check=True)
    if not (ROOT / stage.path).exists():
        raise SystemExit(f"frontier: {stage.path} is missing (make sample builds it)")
    with tempfile.TemporaryDirectory(prefix=f"frontier-{stage.key}-") as tmp_name:
        tmp = Path(tmp_name)
        # warm the kernels' cache (a compile would otherwise land in the first measured process); a
        # small render of the stage itself would light the whole forest, minutes on the large ones
        run(["warm", "-q"], "sylva warm")
        refs = reference(tmp, stage, stage.error_frames, 0)
        noise = reference(tmp, stage, stage.noise_frames, 1)
        from sylva.tools import metrics

        floor = [metrics.compare(rgb(Path(noise["files"][f"{f:g}"])), rgb(Path(refs["files"][f"{f:g}"])))["flip"]
                 for f in stage.noise_frames]
        say(f"{stage.key}: noise floor FLIP {np.mean(floor):.4f} (frames {frames_arg(stage.noise_frames)})")
        bakes, files, results = {}, {}, {}
        for p in points:
            files[p.name] = overlay(tmp, stage, p.forest)
            if p.bake_key is not None and p.bake_key not in bakes:
                bake_dir = tmp / f"bake{len(bakes)}"
                argv = ["bake", files[p.name], "--bake-dir", bake_dir, *p.bake_args(stage.resolution)]
                if p.family == "auto":
                    argv += ["--method", "auto", "--error-budget", dict(p.args)["--error-budget"]]
                say(f"{stage.key}: bake for {p.name}")
                seconds = run(argv, f"{p.name}: sylva bake")
                size = sum(f.stat().st_size for f in bake_dir.rglob("*") if f.is_file())
                bakes[p.bake_key] = {"dir": bake_dir, "seconds": seconds, "bytes": size, "for": p.name}
        for p in points:
            bake_dir = bakes[p.bake_key]["dir"] if p.bake_key else None
            if p.name == "volume":     # the reference itself: its own run, with the noise floor as its error
                results[p.name] = {"error": {"mean_flip": float(np.mean(floor)), "max_flip": float(np.max(floor)),
                                             "popping": 0.0, "popping_abs": 0.0, "noise_floor": True,
                                             "mean_interval_seconds": float(np.mean(
                                                 list(refs["frame_seconds"].values())[1:]))}}
                continue
            say(f"{stage.key}: error run of {p.name}")
            results[p.name] = {"error": error_run(tmp, stage, p, files[p.name], bake_dir, refs)}
            e = results[p.name]["error"]
            say(f"{stage.key}: {p.name}: FLIP {e['mean_flip']:.4f} (max {e['max_flip']:.4f}), "
                f"{e['mean_interval_seconds']:.2f} s a frame in the error run")
        timed = [p for p in points if runs_shot(results[p.name]["error"], shot_limit)]
        for k in range(repeats):
            for p in (timed if k % 2 == 0 else timed[::-1]):
                say(f"{stage.key}: shot run {k + 1}/{repeats} of {p.name}")
                bake_dir = bakes[p.bake_key]["dir"] if p.bake_key else None
                results[p.name].setdefault("shot_runs", []).append(shot_run(tmp, stage, p, files[p.name], bake_dir))
        n_shot = int(stage.shot[1] - stage.shot[0] + 1)
        for p in points:
            res = results[p.name]
            bake = bakes[p.bake_key] if p.bake_key else None
            res.update(family=p.family, settings=p.settings, forest=p.forest, args=[list(a) for a in p.args],
                       bake_seconds=bake["seconds"] if bake else 0.0, bake_bytes=bake["bytes"] if bake else 0)
            if p.name == "volume":
                res["error"]["rows"] = [{"frame": float(f), "interval_seconds": float(g)}
                                        for f, g in refs["frame_seconds"].items()]
            figures(res, n_shot, stage.shot_frames)
        return {"stage": stage.path, "what": stage.what, "resolution": f"{stage.resolution[0]}x{stage.resolution[1]}",
                "error_frames": list(stage.error_frames), "shot": list(stage.shot), "shot_frames": stage.shot_frames,
                "noise_frames": list(stage.noise_frames), "noise_floor": float(np.mean(floor)),
                "noise_floor_max": float(np.max(floor)), "reference_frame_seconds": refs["frame_seconds"],
                "reference_timings": refs["timings"],
                "bakes": {b["for"]: {"seconds": b["seconds"], "bytes": b["bytes"]} for b in bakes.values()},
                "points": results, "shot_keys": [f"shot_{n_shot}_seconds", f"shot_{stage.shot_frames}_seconds"],
                "measured": time.strftime("%Y-%m-%d %H:%M"), "commit": _commit(), "repeats": repeats,
                "shot_limit": shot_limit}


def consecutive_interval(rows) -> float | None:
    """The mean interval of the error frames that follow the frame before
    them (80 after 79 is not among them; 81 after 80 is): what a frame costs
    in a consecutive shot. An interval after a jump along the camera path
    (1 to 80) also pays the light of every tree the jump brings into view."""
    gaps = [b["interval_seconds"] for a, b in zip(rows, rows[1:]) if b["frame"] - a["frame"] == 1]
    return float(np.mean(gaps)) if gaps else None


def frame_estimate(error: dict) -> float:
    """What the error run says a frame of the shot costs: the consecutive
    error frames' interval, else the run's mean. A point runs its shot when this
    is within the shot limit. The run's mean would also count the first
    frame's set-up and the jump's new light: on the large forest the blend at
    7.5 degrees had a mean of 6.97 s (40.2, 12.7 and 1.2 s on frames 1, 80
    and 81) and ran no shot."""
    rows = error.get("rows") or []
    return consecutive_interval(rows) or error["mean_interval_seconds"]


def runs_shot(error: dict, shot_limit: float) -> bool:
    """Whether a point's shot run is made: its frame estimate within the limit."""
    return frame_estimate(error) <= shot_limit


def figures(res: dict, n_shot: int, shot_frames: int) -> None:
    """A point's seconds a frame and a shot: from its shot runs, else (too slow
    to run the shot: `estimated`) from its error run, a frame costing what a
    consecutive error frame did and the shot its first frame's process time
    plus that for every other frame."""
    runs = res.get("shot_runs")
    if runs:
        per_frame = float(np.median([r["median_frame_seconds"] for r in runs]))
        process = float(np.median([r["process_seconds"] for r in runs]))
        res["estimated"] = False
    else:
        rows = res["error"]["rows"]
        per_frame = frame_estimate(res["error"])
        process = rows[0]["interval_seconds"] + (n_shot - 1) * per_frame
        res["estimated"] = True
    res["seconds_a_frame"] = per_frame
    res[f"shot_{n_shot}_seconds"] = res["bake_seconds"] + process
    res[f"shot_{shot_frames}_seconds"] = res["bake_seconds"] + process + (shot_frames - n_shot) * per_frame


def keep_earlier(earlier: dict | None, r: dict) -> None:
    """A run of some points of a stage measured before (same resolution, error
    frames and shot): the earlier run's other points stay listed in
    r["earlier_points"], each with the commit and date of its run, but neither
    frontier nor the headline uses them (their times were not measured beside
    these). Points this run measured replace their earlier selves."""
    if not earlier or any(earlier.get(k) != r[k] for k in ("resolution", "error_frames", "shot")):
        return
    kept = {**earlier.get("earlier_points", {}),
            **{n: {**p, "commit": earlier["commit"], "measured": earlier["measured"]}
               for n, p in earlier["points"].items()}}
    r["earlier_points"] = {n: p for n, p in kept.items() if n not in r["points"]}


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
    except OSError:
        return ""


# ---------------------------------------------------------------- the frontier

def pareto(points: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """(flip, seconds, name) points on the frontier: none both more accurate and faster."""
    out, best = [], math.inf
    for f, t, name in sorted(points):
        if t < best:
            out.append((f, t, name))
            best = t
    return out


def time_at(flip: float, frontier: list[tuple[float, float, str]]) -> tuple[float, bool]:
    """The volume frontier's seconds at this FLIP: log-interpolated between the
    frontier points around it; (seconds, beyond the ladder's cheapest point)."""
    if flip >= frontier[-1][0]:
        return frontier[-1][1], flip > frontier[-1][0]
    if flip <= frontier[0][0]:
        return frontier[0][1], False
    for (f0, t0, _), (f1, t1, _) in zip(frontier, frontier[1:]):
        if f0 <= flip <= f1:
            u = (flip - f0) / (f1 - f0)
            return math.exp(math.log(t0) + u * (math.log(t1) - math.log(t0))), False
    raise AssertionError("unreachable")


def headline(stage_result: dict) -> dict:
    points = stage_result["points"]
    shot_key = stage_result["shot_keys"][-1]
    vol = [(p["error"]["mean_flip"], p["seconds_a_frame"], n) for n, p in points.items() if p["family"] == "volume"]
    vol_shot = [(p["error"]["mean_flip"], p[shot_key], n) for n, p in points.items() if p["family"] == "volume"]
    frontier, frontier_shot = pareto(vol), pareto(vol_shot)
    reference_frame = points["volume"]["seconds_a_frame"]
    rows = {}
    for name, p in points.items():
        flip = p["error"]["mean_flip"]
        t, beyond = time_at(flip, frontier)
        ts, beyond_s = time_at(flip, frontier_shot)
        p["per_frame_speedup_vs_volume_frontier"] = t / p["seconds_a_frame"]
        p["shot_speedup_vs_volume_frontier"] = ts / p[shot_key]
        p["speedup_vs_reference"] = reference_frame / p["seconds_a_frame"]
        p["beyond_volume_ladder"] = bool(beyond or beyond_s)
        rows[name] = p
    others = [n for n, p in points.items() if p["family"] != "volume"]
    # the best point at an error some volume setting also reaches (a speedup at equal FLIP); only
    # when none is, the best above them all (against the cheapest volume, which is more accurate)
    within = [n for n in others if not points[n]["beyond_volume_ladder"]] or others
    best = max(within, key=lambda n: points[n]["per_frame_speedup_vs_volume_frontier"]) if within else None
    head = None
    if best:
        p = points[best]
        head = {"method": p["family"] if p["family"] == "auto" else "impostor", "point": best,
                "settings": {"forest": p["forest"], "args": p["args"], "delegate": p["settings"]},
                "mean_flip": p["error"]["mean_flip"], "max_flip": p["error"]["max_flip"],
                "seconds_a_frame": p["seconds_a_frame"],
                "per_frame_speedup_vs_volume_frontier": p["per_frame_speedup_vs_volume_frontier"],
                "shot_speedup_vs_volume_frontier": p["shot_speedup_vs_volume_frontier"],
                "speedup_vs_reference": p["speedup_vs_reference"],
                "beyond_volume_ladder": p["beyond_volume_ladder"]}
    stage_result["volume_frontier"] = [n for _, _, n in frontier]
    stage_result["volume_frontier_shot"] = [n for _, _, n in frontier_shot]
    stage_result["other_frontier"] = [n for _, _, n in pareto([(points[n]["error"]["mean_flip"],
                                                                 points[n]["seconds_a_frame"], n) for n in others])]
    return head


def plot(key: str, stage_result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = stage_result["points"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    colours = {"volume": "tab:blue", "impostor": "tab:orange", "auto": "tab:green"}
    for ax, what, label in ((axes[0], "seconds_a_frame", "seconds a frame"),
                            (axes[1], stage_result["shot_keys"][-1], f"seconds a {stage_result['shot_frames']}-frame "
                                                                      "shot, end to end")):
        for fam, colour in colours.items():
            names = [n for n, p in points.items() if p["family"] == fam]
            if not names:
                continue
            xs = [points[n]["error"]["mean_flip"] for n in names]
            ys = [points[n][what] for n in names]
            marker = "o" if fam == "volume" else ("s" if fam == "impostor" else "^")
            timed = [not points[n].get("estimated") for n in names]
            for kind in (True, False):      # hollow: not timed over the shot (from its error frames)
                at = [k for k, t in enumerate(timed) if t == kind]
                if at:
                    ax.scatter([xs[k] for k in at], [ys[k] for k in at], s=28, marker=marker,
                               label=fam if kind else f"{fam} (estimated from error frames)",
                               color=colour if kind else "none", edgecolors=colour)
            front = pareto(list(zip(xs, ys, names)))
            ax.plot([f for f, _, _ in front], [t for _, t, _ in front], color=colour, alpha=0.6)
            for x, y, n in zip(xs, ys, names):
                ax.annotate(n, (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        peers = stage_result.get("peers", {}).get("points", {})
        peers = {n: p for n, p in peers.items() if "mean_flip" in p["error"]}
        if peers:       # an outside renderer (benchmarks/peer_cycles.py): FLIP on its own frames
            frames = ", ".join(f"{f:g}" for f in stage_result["peers"]["frames"])
            xs = [p["error"]["mean_flip"] for p in peers.values()]
            ys = [p[what] for p in peers.values()]
            ax.scatter(xs, ys, color="tab:red", marker="D", s=28, label=f"Blender Cycles (frames {frames})")
            for x, y, n in zip(xs, ys, peers):
                ax.annotate(n, (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.axvline(stage_result["noise_floor"], color="grey", ls=":", lw=1)
        ax.set_xlabel("FLIP against the converged reference (dotted: its noise floor)")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"Sylva frontier: {stage_result['what']} ({stage_result['resolution']}, 2 cores)", fontsize=10)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".part.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stages", default="forest,large,detailed")
    ap.add_argument("--points", help="comma-separated point names (default: all)")
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    ap.add_argument("--repeats", type=int, default=2, help="shot runs per point, interleaved (default 2)")
    ap.add_argument("--shot-limit", type=float,
                    help="points slower than this many seconds a frame skip the shot run (default: the stage's, "
                         + ", ".join(f"{k} {v.shot_limit:g}" for k, v in STAGES.items()) + ")")
    ap.add_argument("--res", nargs=2, type=int, metavar=("W", "H"), help="override every stage's resolution (a trial)")
    ap.add_argument("--error-frames", help="override every stage's error frames (a trial), e.g. 1,2,3")
    ap.add_argument("--shot", help="override every stage's consecutive run (a trial), e.g. 4:7")
    ap.add_argument("--recompute", action="store_true",
                    help="render nothing: the stages' figures, frontiers, headline and plots again from "
                         "frontier.json's measurements (after a change to how they are derived)")
    args = ap.parse_args()
    stages = [s for s in args.stages.split(",") if s]
    for s in stages:
        if s not in STAGES:
            raise SystemExit(f"--stages: {s!r} is not one of {', '.join(STAGES)}")
    names = QUICK if args.quick else ([n.strip() for n in args.points.split(",")] if args.points else
                                      [p.name for p in POINTS])
    by_name = {p.name: p for p in POINTS}
    for n in names:
        if n not in by_name:
            raise SystemExit(f"--points: {n!r} is not one of {', '.join(by_name)}")
    if "volume" not in names:
        names = ["volume", *names]
    points = [by_name[n] for n in names]
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / "frontier.json"
    trial = bool(args.res or args.error_frames or args.shot)
    if trial:
        out = RESULTS / "frontier_trial.json"      # a trial never replaces the measured results
    result = json.loads(out.read_text()) if out.exists() else {}
    result.setdefault("stages", {})
    result.setdefault("headline", {})
    from dataclasses import replace

    if args.recompute:
        for s in stages:
            r = result["stages"].get(s)
            if r is None:
                continue
            n_shot = int(r["shot"][1] - r["shot"][0] + 1)
            for p in r["points"].values():
                if p["family"] == "volume" and "rows" not in p["error"] and p.get("estimated"):
                    p["error"]["rows"] = [{"frame": float(f), "interval_seconds": float(g)}
                                          for f, g in r["reference_frame_seconds"].items()]
                figures(p, n_shot, r["shot_frames"])
            result["headline"][s] = headline(r)
            plot(s, r, out.with_name(f"{out.stem}_{s}.png"))
            report(s, r, result["headline"][s])
        tmp = out.with_suffix(".part")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        os.replace(tmp, out)
        return 0
    for s in stages:
        stage = STAGES[s]
        if args.res:
            stage = replace(stage, resolution=tuple(args.res))
        if args.error_frames:
            frames = tuple(float(f) for f in args.error_frames.split(","))
            stage = replace(stage, error_frames=frames, noise_frames=frames[:1])
        if args.shot:
            a, b = args.shot.split(":")
            stage = replace(stage, shot=(float(a), float(b)))
        r = measure_stage(stage, points, args.repeats,
                          stage.shot_limit if args.shot_limit is None else args.shot_limit)
        if args.points and not trial:
            keep_earlier(result["stages"].get(s), r)
        earlier = result["stages"].get(s) or {}
        if not trial and "peers" in earlier and earlier.get("resolution") == r["resolution"]:
            # the outside renderer's points (benchmarks/peer_cycles.py) stay, with their own date and
            # commit, measured against the earlier run's volume frontier (its speedups say so)
            r["peers"] = earlier["peers"]
        result["headline"][s] = headline(r)
        result["stages"][s] = r
        tmp = out.with_suffix(".part")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        os.replace(tmp, out)
        plot(s, r, out.with_name(f"{out.stem}_{s}.png"))
        report(s, r, result["headline"][s])
    return 0


def report(key: str, r: dict, head: dict | None) -> None:
    print(f"[{key}] {r['what']}, {r['resolution']}: noise floor FLIP {r['noise_floor']:.4f}")
    shot_key = r["shot_keys"][-1]
    for name, p in sorted(r["points"].items(), key=lambda kv: kv[1]["error"]["mean_flip"]):
        e = p["error"]
        est = " (estimated)" if p["estimated"] else ""
        print(f"[{key}] {name:32s} FLIP {e['mean_flip']:.4f} max {e['max_flip']:.4f}  {p['seconds_a_frame']:7.3f} s a "
              f"frame  shot {p[shot_key]:8.1f} s{est}  vs volume frontier {p['per_frame_speedup_vs_volume_frontier']:5.2f}x"
              f" a frame, {p['shot_speedup_vs_volume_frontier']:5.2f}x a shot")
    if head:
        print(f"[{key}] headline: {head['point']} at FLIP {head['mean_flip']:.4f}: "
              f"{head['per_frame_speedup_vs_volume_frontier']:.2f}x a frame, "
              f"{head['shot_speedup_vs_volume_frontier']:.2f}x a shot against the volume frontier "
              f"({head['speedup_vs_reference']:.1f}x the converged reference)")


if __name__ == "__main__":
    sys.exit(main())
