"""Rebuild every file under sample_stages/ from the procedural generator.

    python sample_stages/build.py [OUT_DIR]

Writes, under OUT_DIR (default: this folder):
  assets/trees/<name>/   one component asset per tree (payload, .vti fields)
  layout/forest_layout.usda   the paper's forest: 8 prototypes, 128 trees on 8 x 16
  forest.usda            the shot: ground, sun, sky, fly-over camera 1-120 @ 24 fps,
                         RenderSettings (1280x720 EXR: colour, alpha, depth)
  single_tree.usda       one tree, camera orbit at 15 degrees elevation (paper 6.1)
  single_tree_vdb.usda   the same, its oak an OpenVDB asset (assets/trees/oak_vdb)
  large_forest.usda      the same shot over 128 x 128 = 16,384 trees (layout/large_forest_layout.usdc)
Any size: build.py --forest N [--name NAME] [OUT_DIR] writes OUT_DIR/forest_N.usda.
The output is deterministic; tests rebuild it and compare with the committed files.

build.py --detailed [--size N] [OUT_DIR] (make sample runs it, about 30 s; not
committed, it is made from the same seeds) writes
  assets/trees_detailed/<name>/   the eight sample species on 192^3 grids with a finer
                         octave of leaf noise (clumps and gaps about 4 voxels wide)
  layout/detailed_forest_layout.usda   the sample forest's 128 trees over them
  detailed_forest.usda   the sample shot over that layout
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

import sylva  # noqa: F401  (registers the schemas before any stage is made)
from pxr import Usd, UsdGeom
from sylva.scene import authoring, trees

SEED = 1999
DETAILED_SIZE = 192    # detailed_forest.usda: grid points per axis of its trees
DETAILED_LEAF = 48     # ... and the lattice cells of their fine leaf noise (4 voxels at 192)
LARGE = 128 * 128      # large_forest.usda: the scale benchmark's largest forest
GRID = (8, 16)
SPACING = 12.0
TREE_HEIGHT = 10.0

# fly-over keys: (frame, eye, target) in metres. Starts looking far across the
# forest, rises to look down on it, skims low between trees, climbs out.
CAMERA_KEYS = [
    (1, (-20.0, -125.0, 7.0), (0.0, 30.0, 4.0)),
    (30, (-60.0, -55.0, 28.0), (0.0, -15.0, 3.0)),
    (55, (-30.0, 5.0, 48.0), (10.0, 10.0, 0.0)),
    (80, (24.0, 12.0, 7.5), (32.0, 45.0, 6.0)),
    (100, (62.0, 58.0, 18.0), (5.0, 30.0, 4.0)),
    (120, (70.0, 130.0, 34.0), (0.0, 0.0, 2.0)),
]


def catmull_rom(keys, t):
    """Centripetal-free (uniform) Catmull-Rom through keyed 3-vectors at time t."""
    times = [k[0] for k in keys]
    i = max(0, min(len(keys) - 2, int(np.searchsorted(times, t, side="right")) - 1))
    p = [np.asarray(keys[max(0, min(len(keys) - 1, j))][1], float) for j in range(i - 1, i + 3)]
    u = (t - times[i]) / (times[i + 1] - times[i])
    return 0.5 * ((2 * p[1]) + (-p[0] + p[2]) * u + (2 * p[0] - 5 * p[1] + 4 * p[2] - p[3]) * u * u
                  + (-p[0] + 3 * p[1] - 3 * p[2] + p[3]) * u ** 3)


def forest_instances():
    rng = np.random.default_rng(SEED)
    nx, ny = GRID
    positions, rotations, scales, protos = [], [], [], []
    for j in range(ny):
        for i in range(nx):
            x = (i - (nx - 1) / 2) * SPACING + rng.uniform(-1.5, 1.5)
            y = (j - (ny - 1) / 2) * SPACING + rng.uniform(-1.5, 1.5)
            positions.append((round(x, 3), round(y, 3), 0.0))
            rotations.append(round(float(rng.uniform(-12, 12)), 2))   # small jitter: one sun per bake
            scales.append(round(float(rng.uniform(0.85, 1.15)), 3))
            protos.append(int(rng.integers(0, len(trees.SAMPLE_NAMES))))
    return positions, rotations, scales, protos


def scatter(n: int, seed: int = SEED):
    """n trees on a jittered square grid of ceil(sqrt(n)) columns at SPACING,
    centred on the origin (the first n cells, row by row): the layout of
    large_forest.usda and of any `--forest N`, around the sample's camera path."""
    rng = np.random.default_rng(seed + n)
    cols = int(math.ceil(math.sqrt(n)))
    rows = int(math.ceil(n / cols))
    positions, rotations, scales, protos = [], [], [], []
    for k in range(n):
        j, i = divmod(k, cols)
        x = (i - (cols - 1) / 2) * SPACING + rng.uniform(-1.5, 1.5)
        y = (j - (rows - 1) / 2) * SPACING + rng.uniform(-1.5, 1.5)
        positions.append((round(x, 3), round(y, 3), 0.0))
        rotations.append(round(float(rng.uniform(-12, 12)), 2))
        scales.append(round(float(rng.uniform(0.85, 1.15)), 3))
        protos.append(int(rng.integers(0, len(trees.SAMPLE_NAMES))))
    return positions, rotations, scales, protos


def write_forest_shot(out: Path, n: int, name: str) -> Path:
    """<out>/<name>.usda: the sample shot (camera path, sun, sky, ground, settings)
    over a forest of n sample trees (layout/<name>_layout.usdc, a binary crate:
    16,384 instances are 0.5 MB there), referencing the assets under <out>/assets."""
    out = Path(out)
    positions, rotations, scales, protos = scatter(n)
    authoring.write_forest_layout(
        out / "layout" / f"{name}_layout.usdc",
        {t: f"../assets/trees/{t}/{t}.usda" for t in trees.SAMPLE_NAMES},
        positions, rotations, scales, protos,
        method="impostor", lodTarget=1.0, errorBudget=0.075, azimuthStep=30.0, elevationStep=30.0)
    half = (int(math.ceil(math.sqrt(n))) * SPACING) / 2 + 20.0
    return _write_shot(out / f"{name}.usda", f"./layout/{name}_layout.usdc", ground=max(200.0, half))


def build(out: Path) -> None:
    out = Path(out)
    asset_root = out / "assets" / "trees"
    for k, name in enumerate(trees.SAMPLE_NAMES):
        authoring.write_tree_asset(asset_root, name, trees.spec_for(name, seed=SEED + k,
                                                                     height=TREE_HEIGHT))
    positions, rotations, scales, protos = forest_instances()
    authoring.write_forest_layout(
        out / "layout" / "forest_layout.usda",
        {n: f"../assets/trees/{n}/{n}.usda" for n in trees.SAMPLE_NAMES},
        positions, rotations, scales, protos,
        method="impostor", lodTarget=1.0, errorBudget=0.075, azimuthStep=30.0, elevationStep=30.0)
    # the same oak as an OpenVDB asset (OpenVDBAsset fields density and Cd)
    authoring.write_tree_asset(asset_root, "oak_vdb", trees.spec_for("oak", seed=SEED + trees.SAMPLE_NAMES.index("oak"),
                                                                      height=TREE_HEIGHT), fmt="vdb")
    _write_shot(out / "forest.usda")
    _write_single_tree(out / "single_tree.usda")
    _write_single_tree(out / "single_tree_vdb.usda", "oak_vdb")
    write_forest_shot(out, LARGE, "large_forest")


def build_detailed(out: Path, size: int = DETAILED_SIZE) -> Path:
    """detailed_forest.usda: the sample forest's layout and shot over the eight
    species at size^3 with fine leaf noise (its lattice scaled with the size)."""
    out = Path(out)
    root = out / "assets" / "trees_detailed"
    leaf = max(4, round(DETAILED_LEAF * size / DETAILED_SIZE))
    for k, name in enumerate(trees.SAMPLE_NAMES):
        authoring.write_tree_asset(root, name, trees.spec_for(name, seed=SEED + k, size=size, height=TREE_HEIGHT,
                                                              leaf_detail=leaf))
    positions, rotations, scales, protos = forest_instances()
    authoring.write_forest_layout(
        out / "layout" / "detailed_forest_layout.usda",
        {n: f"../assets/trees_detailed/{n}/{n}.usda" for n in trees.SAMPLE_NAMES},
        positions, rotations, scales, protos,
        method="impostor", lodTarget=1.0, errorBudget=0.075, azimuthStep=30.0, elevationStep=30.0)
    return _write_shot(out / "detailed_forest.usda", "./layout/detailed_forest_layout.usda")


def _shot_stage(path: Path, start: float, end: float, ground: float | None = None) -> Usd.Stage:
    stage = authoring.new_layer_stage(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    if ground is None:
        authoring.define_environment(stage)
    else:
        authoring.define_environment(stage, ground_size=2 * ground)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    return stage


def _write_shot(path: Path, layout: str = "./layout/forest_layout.usda", ground: float | None = None) -> Path:
    stage = _shot_stage(path, 1, 120, ground)
    forest = stage.DefinePrim("/World/Forest")
    forest.GetReferences().AddReference(layout)
    keys = {}
    for f in range(1, 121):
        eye = catmull_rom([(k[0], k[1]) for k in CAMERA_KEYS], f)
        target = catmull_rom([(k[0], k[2]) for k in CAMERA_KEYS], f)
        keys[float(f)] = authoring.look_at(np.round(eye, 4), np.round(target, 4))
    UsdGeom.Scope.Define(stage, "/Cameras")
    authoring.define_camera(stage, "/Cameras/main", keys)
    authoring.define_render_settings(stage, "/Cameras/main", (1280, 720), f"render/{path.stem}.####.exr")
    return authoring.save_layer_stage(stage, path)


def _write_single_tree(path: Path, asset: str = "oak") -> None:
    stage = _shot_stage(path, 1, 48)
    tree = stage.DefinePrim("/World/Tree")
    tree.GetReferences().AddReference(f"./assets/trees/{asset}/{asset}.usda")
    keys = {}
    radius, elev, target = 32.0, math.radians(15.0), (0.0, 0.0, 5.0)
    for f in range(1, 49):
        az = 2 * math.pi * (f - 1) / 48
        eye = (radius * math.cos(elev) * math.cos(az), radius * math.cos(elev) * math.sin(az),
               target[2] + radius * math.sin(elev))
        keys[float(f)] = authoring.look_at(np.round(eye, 4), target)
    UsdGeom.Scope.Define(stage, "/Cameras")
    authoring.define_camera(stage, "/Cameras/orbit", keys, horizontal_aperture=24.0,
                            vertical_aperture=24.0)
    authoring.define_render_settings(stage, "/Cameras/orbit", (512, 512), f"render/{path.stem}.####.exr")
    authoring.save_layer_stage(stage, path)


def main(argv) -> int:
    """build.py [OUT_DIR]: everything; build.py --forest N [--name NAME] [OUT_DIR]:
    one shot of N trees (the assets are built first if OUT_DIR has none)."""
    import argparse

    p = argparse.ArgumentParser(prog="sample_stages/build.py")
    p.add_argument("out", nargs="?", type=Path, default=Path(__file__).resolve().parent)
    p.add_argument("--forest", type=int, metavar="N", help="write only a shot of N trees")
    p.add_argument("--name", help="its file name (default forest_N)")
    p.add_argument("--detailed", action="store_true", help="write only detailed_forest.usda and its trees")
    p.add_argument("--size", type=int, default=DETAILED_SIZE,
                   help=f"--detailed: grid points per axis (default {DETAILED_SIZE})")
    a = p.parse_args(argv)
    if a.detailed:
        if not 8 <= a.size <= trees.MAX_SIZE:
            p.error(f"--size {a.size}: from 8 to {trees.MAX_SIZE}")
        print(build_detailed(a.out, a.size))
        return 0
    if a.forest is None:
        build(a.out)
        return 0
    if not 1 <= a.forest <= 1_000_000:
        p.error(f"--forest {a.forest}: from 1 to 1000000 trees")
    if not (a.out / "assets" / "trees").is_dir():
        for k, name in enumerate(trees.SAMPLE_NAMES):
            authoring.write_tree_asset(a.out / "assets" / "trees", name,
                                       trees.spec_for(name, seed=SEED + k, height=TREE_HEIGHT))
    print(write_forest_shot(a.out, a.forest, a.name or f"forest_{a.forest}"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
