"""The `sylva` command line.

    sylva validate STAGE
    sylva trees OUT_DIR [--species oak pine ...] [--seed N] [--size N] [--format vti|npz|vdb] [--asset]
    sylva plugins
    sylva warm [-q]
    sylva render STAGE [--frames SPEC] [--method volume] [--camera PRIM] [--res W H] [-o PATTERN]

Exit codes: 0 ok, 2 bad input or usage (message, no traceback), 1 internal error.
"""
from __future__ import annotations

import argparse
import signal
import math
import sys
import traceback
from pathlib import Path

import sylva
from sylva.errors import InputError, SylvaError


def _frame_options() -> argparse.ArgumentParser:
    """Options shared by every command that renders or processes frames."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("stage", help="the USD stage file")
    p.add_argument("--frames", "-f", metavar="SPEC",
                   help="frames in usdrecord's grammar: 1:120, 101:148x2,150 (default: the "
                        "stage's start frame)")
    p.add_argument("--camera", metavar="PRIM", help="camera prim path (default: render settings' camera)")
    p.add_argument("--res", nargs=2, type=int, metavar=("W", "H"), help="override the resolution")
    p.add_argument("-o", "--output", metavar="PATTERN",
                   help="output file pattern with #### or $F4 for the frame (default: the "
                        "render product's name)")
    p.add_argument("--settings", metavar="PRIM", help="UsdRenderSettings prim (default: the "
                   "stage's renderSettingsPrimPath)")
    return p


COMPILING = ("render", "bake", "emit", "compare", "preview", "import-mesh")   # commands that run kernels
DEEP_SAMPLES = 32      # sylva render --deep: samples a deep pixel holds at most


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sylva", description="Sylva: volumetric forests in USD "
                                     "pipelines, rendered by multi-projection 3D textures.")
    from sylva import __version__

    parser.add_argument("--version", action="version", version=f"sylva {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    v = sub.add_parser("validate", help="check a stage: USD's validators plus Sylva's")
    v.add_argument("stage")
    v.set_defaults(func=cmd_validate)

    t = sub.add_parser("trees", help="generate procedural tree volumes")
    from sylva.scene.trees import SPECIES

    t.add_argument("out", type=Path, help="output folder")
    t.add_argument("--species", nargs="+", default=["all"], choices=[*SPECIES, "all"])
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--size", type=int, default=64, help="grid points per axis (default 64)")
    t.add_argument("--height", type=float, default=10.0, help="tree height in world units")
    t.add_argument("--format", choices=["vti", "npz", "vdb"], default="vti",
                   help="field file format (vdb: OpenVDB, grids density and Cd; with --asset, OpenVDBAsset fields)")
    t.add_argument("--asset", action="store_true",
                   help="also write a USD component asset per tree (<name>/<name>.usda)")
    t.set_defaults(func=cmd_trees)

    b = sub.add_parser("bake", parents=[_frame_options()],
                       help="bake fixed-direction and shadow textures for what the camera path needs")
    b.add_argument("--explain", action="store_true", help="print the demand per prototype; bake nothing")
    b.add_argument("--force", action="store_true", help="re-bake even when the cache is current")
    b.add_argument("--asset", nargs="+", metavar="NAME", help="bake only these tree assets (farm tasks)")
    b.add_argument("--bake-dir", type=Path, help="bake folder (default: bake/ beside the stage)")
    b.add_argument("--azimuth-step", type=float, help="override the forest's azimuth step (degrees)")
    b.add_argument("--elevation-step", type=float, help="override the forest's elevation step (degrees)")
    b.add_argument("--max-resolution", type=int, default=256, help="largest tile size (default 256)")
    b.add_argument("--method", choices=["impostor", "auto"],
                   help="the method the bake is for (default: the forest's sylva:forest:method); auto bakes "
                        "only the views and texel sizes its impostors can ask for at the error budget")
    b.add_argument("--error-budget", type=float,
                   help="auto: the predicted mean FLIP a frame may have (default: the forest's errorBudget)")
    b.set_defaults(func=cmd_bake)

    e = sub.add_parser("emit", parents=[_frame_options()],
                       help="per-frame view textures and billboard / shadow-card layers")
    e.add_argument("--bake-dir", type=Path, help="bake folder (default: bake/ beside the stage)")
    e.add_argument("--emit-dir", type=Path, help="emit folder (default: emit/ beside the stage)")
    e.add_argument("--lod-target", type=float, help="texels per screen pixel (default: the forest's lodTarget)")
    e.add_argument("--warp", choices=["splat", "gather"], default="splat",
                   help="how four baked views become a view texture: splat (the paper's forward warp, the "
                        "default) or gather (per texel a ray met with each view by its depth)")
    e.add_argument("--supersample", type=int, default=0,
                   help="texture texels per LOD texel across (default 0: 2 for splat, 1 for gather)")
    e.add_argument("--iterations", type=int, default=1, help="gather: parallax corrections per view (default 1)")
    e.add_argument("--view-error", type=float, default=0.25,
                   help="texels of parallax a view may be off the texture it shares (default 0.25)")
    e.set_defaults(func=cmd_emit)

    c = sub.add_parser("compare", parents=[_frame_options()],
                       help="chart time against error: impostors at several LOD targets versus the reference")
    c.add_argument("--lod-targets", default="1,0.5,0.25", help="texels per screen pixel, comma-separated")
    c.add_argument("--impostor-modes", default="blend,paper", help="impostor modes to chart, comma-separated")
    c.add_argument("--error-budgets", default="0.075,0.035",
                   help="budgets of the auto method to chart (predicted mean FLIP a frame), comma-separated; "
                        "empty: none")
    c.set_defaults(func=cmd_compare)

    pv_ = sub.add_parser("preview", help="look at the stage in 3D: tree volumes, ground, sun, camera path")
    pv_.add_argument("stage", help="the USD stage file")
    pv_.add_argument("--frame", "-f", type=float, help="time code (default: the stage's start)")
    pv_.add_argument("--camera", metavar="PRIM", help="camera prim path (default: render settings' camera)")
    pv_.add_argument("--res", nargs=2, type=int, metavar=("W", "H"), help="override the resolution")
    pv_.add_argument("--settings", metavar="PRIM", help="UsdRenderSettings prim")
    pv_.add_argument("--view", choices=["camera", "overview"], default="camera",
                     help="through the shot camera (default) or from outside with the camera path and frustum")
    pv_.add_argument("--screenshot", metavar="PNG", help="render off screen to this PNG instead of a window")
    pv_.add_argument("--impostors", action="store_true",
                     help="bake and emit the frame and show its billboards (and shadow cards) instead of the volumes")
    pv_.add_argument("--bake-dir", type=Path, help="bake folder for --impostors (default: bake/ beside the output)")
    pv_.add_argument("--emit-dir", type=Path, help="emit folder for --impostors (default: emit/ beside the output)")
    pv_.set_defaults(func=cmd_preview)

    im = sub.add_parser("import-mesh", help="voxelise a tree mesh (OBJ, PLY, USD) into a tree asset")
    im.add_argument("mesh", type=Path, help="the mesh file: .obj .ply .stl .vtk .vtp or .usd/.usda/.usdc")
    im.add_argument("-o", "--output", type=Path, required=True, metavar="ASSET_DIR",
                    help="folder the asset folder <name>/ is written into")
    im.add_argument("--voxel", type=float, help="voxel size in the mesh's units (default: longest extent / 63)")
    im.add_argument("--leaf-density", type=float, default=1.0,
                    help="density of a voxel fully crossed by leaf cards (default 1)")
    im.add_argument("--wood-density", type=float, default=3.0,
                    help="density inside closed parts, trunks and branches (default 3)")
    im.add_argument("--texture", type=Path, help="leaf-card image: alpha as opacity, RGB as colour, at the mesh's UVs")
    im.add_argument("--name", help="asset name (default: the mesh file's stem)")
    im.set_defaults(func=cmd_import_mesh)

    w = sub.add_parser("warm", help="compile every render and bake kernel into this machine's cache, on both "
                       "cores (once per version; a farm node's first task then starts at once)")
    w.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    w.set_defaults(func=cmd_warm)

    pl = sub.add_parser("plugins", help="print the plugin registry, or one delegate's settings")
    pl.add_argument("name", nargs="?", help="a delegate plugin: its settings (name, default, what it takes, "
                                            "meaning) and quality presets")
    pl.set_defaults(func=cmd_plugins)

    r = sub.add_parser("render", parents=[_frame_options()], help="render frames of a stage to EXR")
    r.add_argument("--method", default=None,
                   help="render delegate: impostor (fast, the default unless the forest says "
                        "otherwise), volume (the reference), auto (per tree and frame the cheapest of "
                        "the two that keeps the frame within the error budget), or any delegate plugin")
    r.add_argument("--error-budget", type=float, default=None, metavar="FLIP",
                   help="auto: the predicted mean FLIP a frame may have against the reference (default: the "
                        "forest's errorBudget; 0: the reference, inf: the cheapest impostors)")
    r.add_argument("--bake-dir", type=Path, help="bake folder (default: bake/ beside the output)")
    r.add_argument("--emit-dir", type=Path, help="emit folder (default: emit/ beside the output)")
    r.add_argument("--lod-target", type=float,
                   help="impostor texels per screen pixel (default: the forest's lodTarget)")
    r.add_argument("--impostor-mode", choices=["blend", "paper"], default=None,
                   help="blend: per-pixel view blending of the baked tiles (the default unless the forest's "
                        "impostorMode says otherwise); paper: the paper's per-frame view textures")
    r.add_argument("--write-emit", action="store_true",
                   help="also write what `sylva emit` writes (frame layers, view atlases, clips) per frame")
    r.add_argument("--deep", nargs="?", type=int, const=DEEP_SAMPLES, default=None, metavar="K",
                   help="also write a deep EXR per product (<name>.deep.exr): each pixel's depth-sorted "
                        f"samples, at most K (default {DEEP_SAMPLES}); one camera ray a pixel")
    from sylva.io.imageio import EXR_COMPRESSIONS

    r.add_argument("--exr-compression", choices=EXR_COMPRESSIONS, default="zip",
                   help="the frames' EXR compression, all lossless (default zip; none writes a 1280x720 frame "
                        "in a quarter of zip's CPU time, 50%% larger)")
    r.add_argument("--half", action="store_true",
                   help="colour and alpha as half floats in the frames' EXRs (depth stays float)")
    r.add_argument("--cache-mb", type=float, metavar="MB",
                   help="memory the render may keep between frames (the volume's light, the impostors' maps "
                        "and tiles); beyond it the least recently used is dropped and made again when needed "
                        "(default: $SYLVA_CACHE_MB, else half the memory available)")
    r.add_argument("--no-preview", dest="preview", action="store_false",
                   help="no PNG preview beside each frame")
    r.add_argument("--delegate-setting", "-s", action="append", default=[], metavar="KEY=VALUE",
                   help="a render delegate setting (repeatable), e.g. -s light_step=0.5 -s sky_stride=2 "
                        "for the volume delegate; `sylva plugins NAME` lists a delegate's settings")
    r.add_argument("--quality", metavar="PRESET",
                   help="a preset of the delegate's settings, -s over it. The volume method's: final (its "
                        "defaults, the converged reference), preview and draft (cheaper light, larger steps, "
                        "draft at half resolution; their measured FLIP and seconds are in the README)")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="render the frames as tasks on a running Dask cluster, e.g. tcp://HOST:8786")
    r.add_argument("--chunk", default=None, metavar="N",
                   help="with --scheduler: consecutive frames a task renders (default auto: one chunk "
                        "a worker)")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_render)
    return parser


def cmd_validate(args) -> int:
    from sylva.scene import scene_index
    from sylva.tools import validation

    stage = scene_index.open_stage(args.stage, strict=False)
    problems = validation.validate(stage)
    for p in problems:
        print(p)
    errors = [p for p in problems if p.severity == "error"]
    print(f"{args.stage}: {len(errors)} error(s), {len(problems) - len(errors)} warning(s)")
    return 2 if errors else 0


def cmd_trees(args) -> int:
    from sylva.io import files
    from sylva.scene import authoring, fields, trees
    from sylva.tools import checks

    names = list(trees.SPECIES) if "all" in args.species else args.species
    if not 8 <= args.size <= trees.MAX_SIZE:
        raise InputError(f"--size {args.size}: from 8 to {trees.MAX_SIZE} grid points per axis")
    files.check_memory(trees.BYTES_PER_POINT * float(args.size) ** 3, f"--size {args.size}")
    checks.positive(args.height, "--height", "tree height in world units")
    if not 0 <= args.seed <= 2 ** 32 - 1 - len(names):
        raise InputError(f"--seed {args.seed}: a whole number from 0 to {2 ** 32 - 1 - len(names)}")
    checks.folder(args.out, "OUT")
    for k, name in enumerate(names):
        spec = trees.spec_for(name, seed=args.seed + k, size=args.size, height=args.height)
        if args.asset:
            path = authoring.write_tree_asset(args.out, name, spec, fmt=args.format)
        else:
            path = fields.write_fields(args.out / f"{name}.{args.format}", trees.generate(spec),
                                       spec.origin, (spec.spacing,) * 3)
        print(path)
    return 0


def cmd_bake(args) -> int:
    from sylva.jobs import bake

    if args.output:
        raise InputError("bake writes under --bake-dir, not -o")
    bake.bake(args.stage, args.frames, assets=args.asset, bake_dir=args.bake_dir, force=args.force,
              explain=args.explain, camera=args.camera, resolution=args.res, settings=args.settings,
              az_step=args.azimuth_step, el_step=args.elevation_step, max_resolution=args.max_resolution,
              method=args.method, error_budget=args.error_budget)
    return 0


def cmd_emit(args) -> int:
    from sylva.jobs import emit
    from sylva.method import viewtex

    if args.output:
        raise InputError("emit writes under --emit-dir, not -o")
    emit.emit(args.stage, args.frames, bake_dir=args.bake_dir, emit_dir=args.emit_dir, camera=args.camera,
              resolution=args.res, settings=args.settings, lod_target=args.lod_target,
              synthesis=viewtex.Synthesis(args.warp, args.supersample, args.iterations, args.view_error).check(cli=True))
    return 0


def cmd_compare(args) -> int:
    from sylva.jobs import compare

    try:
        lods = [float(x) for x in args.lod_targets.split(",") if x.strip()]
    except ValueError as exc:
        raise InputError(f"--lod-targets {args.lod_targets!r}: {exc}") from exc
    if not lods or any(not (math.isfinite(t) and t > 0) for t in lods):
        raise InputError(f"--lod-targets {args.lod_targets}: give positive texels per screen pixel, e.g. 1,0.5")
    modes = [m.strip() for m in args.impostor_modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in ("blend", "paper")]
    if unknown or not modes:
        raise InputError(f"--impostor-modes {args.impostor_modes!r}: known modes are blend, paper")
    try:
        budgets = [float(x) for x in args.error_budgets.split(",") if x.strip()] if args.error_budgets else []
    except ValueError as exc:
        raise InputError(f"--error-budgets {args.error_budgets!r}: {exc}") from exc
    bad = [b for b in budgets if not b >= 0]
    if bad:
        raise InputError(f"--error-budgets {bad[0]:g}: the predicted mean FLIP a frame may have, a number >= 0")
    # the charted runs: the impostor delegate in each mode at each LOD target, then the auto delegate
    # at each error budget, all against the volume delegate (the reference)
    runs = [compare.Run(f"{mode}-{lod:g}", "impostor", {"mode": mode, "lod": lod},
                        f"impostor {mode}, {lod:g} texels/pixel") for mode in modes for lod in lods]
    runs += [compare.Run(f"auto-{b:g}", "auto", {"budget": b}, f"auto, budget {b:g}") for b in budgets]
    compare.compare(args.stage, args.frames, runs=runs, reference="volume", out_dir=args.output,
                    camera=args.camera, resolution=args.res, settings=args.settings)
    return 0


def cmd_preview(args) -> int:
    from sylva.jobs import preview

    preview.preview(args.stage, args.frame, camera=args.camera, resolution=args.res, settings=args.settings,
                    screenshot=args.screenshot, view=args.view, impostors=args.impostors, bake_dir=args.bake_dir,
                    emit_dir=args.emit_dir)
    return 0


def cmd_import_mesh(args) -> int:
    from sylva.scene import meshimport

    meshimport.import_mesh(args.mesh, args.output, voxel=args.voxel, leaf_density=args.leaf_density,
                           wood_density=args.wood_density, texture=args.texture, name=args.name,
                           say=lambda m: print(m, file=sys.stderr))
    print(args.output / (args.name or args.mesh.stem) / f"{args.name or args.mesh.stem}.usda")
    return 0


def cmd_warm(args) -> int:
    from sylva.tools import warm

    try:
        warm.warm_all(say=(lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr)))
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


def cmd_plugins(args) -> int:
    from sylva import registry

    if args.name:
        print(registry.delegate(args.name).settings.table())
    else:
        print(registry.describe())
    return 0


def cmd_render(args) -> int:
    from sylva.jobs import render

    job = render.RenderJob.of(args)
    stage, frames, method, out_dir = render.check_job(job)
    if job.scheduler:
        from sylva.jobs import cluster

        written = cluster.render(job, frames, method, out_dir)
    else:
        written = render.render_frames(job, stage, frames, method, out_dir)
    for path in written:
        print(path)
    return 0


class Terminated(BaseException):
    """SIGTERM (what farm managers send to stop a task), raised in the main
    thread like Ctrl-C's KeyboardInterrupt, so every write in flight removes
    its temporary and nothing half-written gets a final name."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        sylva.ensure_registered()       # a plug registry USD cannot read: one line, exit 2
    except sylva.RegistrationError as exc:
        print(f"sylva {args.command}: error: {exc}", file=sys.stderr)
        signal.signal(signal.SIGTERM, previous)
        return 2
    try:
        if args.command in COMPILING and not getattr(args, "quiet", False):
            from sylva.kernels import announce_compiles

            announce_compiles()      # a first run on a machine says why it waits
        return int(args.func(args) or 0)
    except SylvaError as exc:
        print(f"sylva {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"sylva {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"sylva {args.command}: terminated (SIGTERM); nothing half-written is left", file=sys.stderr)
        return 143
    except MemoryError:
        print(f"sylva {args.command}: error: out of memory (lower --res, the grid sizes or the frame count)",
              file=sys.stderr)
        return 2
    except Exception:  # an internal error: keep the traceback for the bug report
        traceback.print_exc()
        print(f"sylva {args.command}: internal error (exit 1)", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
