"""`sylva render`: frames of a stage through a render delegate into EXR products.

husk/usdrecord-style: the UsdRenderSettings (resolution, camera, products and
their vars) drive the render; --res, --camera and -o override them. Each
product is written as EXR (R G B A Z, with method, settings and timings in the
header) plus a PNG preview beside it, on a writer thread while the next frame
renders (FrameWriter). Progress is a bar on a terminal and
`ALF_PROGRESS n%` lines otherwise (farm managers parse those).

The method in the project's words: docs/method.md, section 6.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from sylva import registry
from sylva.cache import Cache, budget_of
from sylva.errors import InputError
from sylva.io import framespec, imageio
from sylva.scene import scene_index
from sylva.tools import checks, warm


@dataclass
class RenderJob:
    """What `sylva render` is asked to do, typed: the CLI's options by name
    (scripts, benchmarks and the farm's chunk tasks build one directly).
    frames: usdrecord's grammar (None: the stage's start frame); res: (W, H);
    output: a file pattern with #### or $F4; settings: a UsdRenderSettings
    prim; method: a delegate plugin (None: the forest's); delegate_setting:
    KEY=VALUE strings as -s takes them; chunk: with a scheduler, frames a task
    (a whole number or "auto")."""
    stage: str
    frames: str | None = None
    camera: str | None = None
    res: tuple[int, int] | None = None
    output: str | None = None
    settings: str | None = None
    method: str | None = None
    bake_dir: str | None = None
    emit_dir: str | None = None
    lod_target: float | None = None
    impostor_mode: str | None = None
    error_budget: float | None = None
    write_emit: bool = False
    deep: int | None = None                    # --deep K (None: no deep EXR)
    delegate_setting: list = field(default_factory=list)
    scheduler: str | None = None
    chunk: object = None                       # None: auto (one chunk a worker)
    quiet: bool = False
    quality: str | None = None                 # a delegate's preset of settings (the volume's QUALITY), -s over it
    delegate_settings: dict | None = None      # the -s settings as checked by check_job()
    exr_compression: str = "zip"               # --exr-compression: the frames' EXR compression (lossless)
    half: bool = False                         # --half: colour and alpha as half floats (depth stays float)
    cache_mb: float | None = None              # --cache-mb: what the delegate keeps between frames (None: the default)
    preview: bool = True                       # --no-preview: no PNG beside each frame

    @classmethod
    def of(cls, options) -> "RenderJob":
        """From parsed CLI options (an argparse Namespace) or a dict of them; other names are left out."""
        given = options if isinstance(options, dict) else vars(options)
        job = cls(**{f.name: given[f.name] for f in fields(cls) if f.name in given})
        for name in ("stage", "output", "bake_dir", "emit_dir"):
            value = getattr(job, name)
            if value is not None:
                setattr(job, name, str(value))
        if job.res is not None:
            job.res = tuple(int(v) for v in job.res)
        return job


class Progress:
    def __init__(self, total: int, label: str, quiet: bool = False):
        self.total, self.label, self.quiet = total, label, quiet
        self.last_pct = -1
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=100, desc=label, unit="%", leave=True, file=sys.stderr)

    def __call__(self, done_units: float) -> None:
        pct = int(100 * done_units / max(self.total, 1))
        if pct <= self.last_pct:
            return
        if self.bar is not None:
            self.bar.update(pct - max(self.last_pct, 0))
        elif not self.quiet:
            print(f"ALF_PROGRESS {pct}%", file=sys.stderr, flush=True)
        self.last_pct = pct

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _outputs(args: RenderJob, scene) -> list[tuple[str, tuple[str, ...]]]:
    """(file pattern, render vars) per product: -o replaces them all with one file."""
    default = ("color", "alpha", "depth")
    if args.output or not scene.products:
        vars_ = tuple(v for v in scene.products[0].vars if v in imageio.CHANNELS) if scene.products else ()
        return [(args.output or "render/frame.####.exr", vars_ or default)]
    out = []
    for product in scene.products:
        checks.product_name(product.name, product.path or product.name)
        unknown = [v for v in product.vars if v not in imageio.CHANNELS]
        if unknown:
            raise InputError(f"render product {product.name}: render var(s) {', '.join(unknown)} are not "
                             f"ones Sylva makes; known: {', '.join(imageio.CHANNELS)}")
        out.append((product.name, tuple(product.vars) or default))
    return out


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def check_job(args: RenderJob):
    """Check the arguments against the stage before any work: (stage, frames,
    method, output folder). Options first, then the stage, its first frame's
    scene and every frame's camera, the render products and the output folder."""
    frames_spec = args.frames
    requested = framespec.parse_frames(frames_spec) if frames_spec is not None else None
    checks.resolution(args.res)
    if args.lod_target is not None:
        checks.positive(args.lod_target, "--lod-target", "texels per screen pixel")
    if args.output:
        checks.output_pattern(args.output, "-o")
    checks.folder(args.bake_dir, "--bake-dir")
    checks.folder(args.emit_dir, "--emit-dir")
    budget_of(args.cache_mb)           # --cache-mb, else $SYLVA_CACHE_MB: checked before any work
    if args.scheduler:
        checks.scheduler_address(args.scheduler)
        checks.chunk(args.chunk)
    elif args.chunk is not None:
        raise InputError(f"--chunk {args.chunk}: frames a task on a Dask cluster; give --scheduler too")
    if args.deep is not None and not 1 <= int(args.deep) <= 4096:
        raise InputError(f"--deep {args.deep}: from 1 to 4096 samples a pixel (no --deep: no deep EXR)")
    deep = int(args.deep or 0)
    if args.exr_compression not in imageio.EXR_COMPRESSIONS:
        raise InputError(f"--exr-compression {args.exr_compression!r}: one of {', '.join(imageio.EXR_COMPRESSIONS)} "
                         "(lossless)")
    stage = scene_index.open_stage(args.stage)
    frames = requested or [stage.GetStartTimeCode() if stage.HasAuthoredTimeCodeRange() else 1.0]
    method = args.method or scene_index.forest_method(stage)
    delegate = registry.delegate(method)
    args.delegate_settings = job_settings(args, delegate, stage)
    if args.output and len(frames) > 1 and not framespec.has_frame_token(args.output):
        raise InputError(f"-o {args.output}: several frames need #### or $F4 in the pattern")
    first = scene_index.read_scene(stage, frames[0], camera=args.camera, resolution=args.res,
                                   settings=args.settings)
    scene_index.read_cameras(stage, frames[1:], camera=args.camera, resolution=args.res, settings=args.settings)
    scene_index.check_instances(stage, frames[1:], first.prototypes)
    if args.res is None:      # the stage's own resolution, checked as --res is
        checks.resolution((first.camera.width, first.camera.height), f"{first.settings_path or 'the stage'}.resolution")
    outputs = _outputs(args, first)
    if not args.output:
        for pattern, _ in outputs:
            if len(frames) > 1 and not framespec.has_frame_token(pattern):
                raise InputError(f"render product {pattern}: several frames need #### or $F4 in its name")
    out_dir = Path(framespec.expand(outputs[0][0], frames[0])).resolve().parent
    delegate.check(delegate_job(args, stage, frames, method, out_dir), first)   # the delegate's own, before any work
    for frame in frames:              # every file the job will write, planned before the first is
        for pattern, vars_ in outputs:
            path = Path(framespec.expand(pattern, frame))
            planned = [path] + ([path.with_suffix(".png")] if "color" in vars_ and args.preview else []) + \
                ([deep_name(path)] if deep else [])
            for p in planned:
                if p.is_dir():
                    raise InputError(f"{p}: frame {frame:g} writes this file, but it is a folder")
    for pattern, _ in outputs:
        folder = Path(framespec.expand(pattern, frames[0])).resolve().parent
        try:   # fail before any work when the output cannot be written
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{folder}: cannot write output: {exc.strerror}") from exc
        if not os.access(folder, os.W_OK):
            raise InputError(f"{folder}: cannot write output: permission denied")
    return stage, frames, method, out_dir


# the render options that set a delegate setting (the delegate declares which: Setting.option)
OPTIONS = {"--lod-target": "lod_target", "--impostor-mode": "impostor_mode", "--error-budget": "error_budget"}


def job_settings(args: RenderJob, delegate, stage) -> dict:
    """The delegate's settings of a job (delegate.Settings.resolve): each from
    its render option, -s, the --quality preset, the forest's authored value,
    the schema's fallback or the default, checked by its declaration."""
    from sylva.scene import scene_index

    return delegate.settings.resolve(args.delegate_setting, args.quality,
                                     {option: getattr(args, name) for option, name in OPTIONS.items()},
                                     scene_index.forest_settings(stage))


def delegate_job(args: RenderJob, stage, frames, method: str, out_dir: Path, cache=None):
    """The delegate's view of this job (delegate.Job)."""
    from sylva import delegate

    settings = args.delegate_settings
    if settings is None:
        settings = job_settings(args, registry.delegate(method), stage)
    return delegate.Job(method=method, stage_path=str(args.stage), stage=stage, frames=[float(f) for f in frames],
                        settings=dict(settings), out_dir=Path(out_dir), camera=args.camera, resolution=args.res,
                        render_settings=args.settings, bake_dir=Path(args.bake_dir) if args.bake_dir else None,
                        emit_dir=Path(args.emit_dir) if args.emit_dir else None, write_emit=bool(args.write_emit),
                        deep=int(args.deep or 0), quiet=bool(args.quiet),
                        cache=Cache(budget_of(args.cache_mb)) if cache is None else cache, say=_say)


def deep_name(path: Path) -> Path:
    """The deep EXR beside a product: render/forest.0001.exr -> render/forest.0001.deep.exr."""
    path = Path(path)
    return path.with_name(f"{path.stem}.deep{path.suffix or '.exr'}")


class FrameWriter:
    """Writes each frame's files on a thread of its own while the next frame
    renders (the render kernels release the GIL; OpenImageIO compresses in
    C++): at most one frame waits, so memory holds two frames' AOVs. A write
    that fails is raised at the next submit or at close, naming the file;
    each file is written under a temporary name and renamed (imageio)."""

    def __init__(self):
        import queue
        import threading

        self._queue = queue.Queue(maxsize=1)
        self._error = None
        self._thread = threading.Thread(target=self._run, name="sylva-frame-writer", daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            task = self._queue.get()
            try:
                if task is None:
                    return
                if self._error is None:
                    task()
            except BaseException as exc:            # raised in the render thread
                self._error = exc
            finally:
                self._queue.task_done()

    def _raise(self):
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc

    def submit(self, task) -> None:
        self._raise()
        self._queue.put(task)

    def close(self, wait: bool = True) -> None:
        """Wait for the frames queued (wait=False: a failed job; what is queued is still written)."""
        self._queue.put(None)
        self._thread.join()
        if wait:
            self._raise()


def _write_frame(path: Path, aovs: dict, vars_, meta: dict, standard: dict, deep: int, args: RenderJob) -> None:
    imageio.write_exr(path, aovs, vars_, meta, standard=standard, half=args.half, float_channels=("Z",),
                      compression=args.exr_compression)
    if "color" in vars_ and args.preview:
        imageio.write_png(path.with_suffix(".png"), aovs["color"])
    if deep:
        imageio.write_deep_exr(deep_name(path), *aovs["deep"], {**meta, "deepSamples": deep}, standard)


def render_frames(args: RenderJob, stage, frames, method, out_dir, delegate_cache=None) -> list[Path]:
    """Render the frames here through the method's delegate session (the
    delegate contract, sylva/delegate.py); returns the files written.

    delegate_cache: what the delegate keeps across frames (a sylva.cache.Cache:
    the volume's light), when the caller keeps it longer than this job (a farm
    worker across the chunks of a shot); by default it lives for this job's
    frames. After each frame it is fitted to its memory budget (--cache-mb)."""
    job = delegate_job(args, stage, frames, method, out_dir, delegate_cache)
    session = registry.delegate(method).open(job)
    deep = int(args.deep or 0)
    fps = float(stage.GetFramesPerSecond() or stage.GetTimeCodesPerSecond() or 24.0)
    progress = Progress(len(frames), f"{method} {Path(args.stage).name}", args.quiet)
    written, said = [], set()
    settings = job.settings
    writer, ok = FrameWriter(), False
    try:
        for n, frame in enumerate(frames):
            aovs = session.render(frame, lambda f, n=n: progress(n + f))
            kept = job.cache.fit()       # what stays for the next frames, within the budget
            stats = aovs.get("stats", {})
            scene = aovs["scene"]
            timings = {k: v for k, v in stats.items() if k.endswith("seconds")}
            meta = {"method": method, "frame": float(frame), "stage": os.path.abspath(args.stage),
                    "camera": scene.camera.path, "settings": scene.settings_path,
                    "resolution": f"{scene.camera.width}x{scene.camera.height}",
                    "timings": {k: round(v, 4) for k, v in timings.items()},
                    "samples": int(stats.get("samples", 0))}
            counts = {k: int(v) for k, v in stats.items()      # what the delegate counted (the light it made)
                      if k != "samples" and isinstance(v, (int, np.integer)) and not isinstance(v, bool)}
            if counts:
                meta["counts"] = counts
            if settings:
                meta["delegateSettings"] = settings
            meta["cache"] = {"keptBytes": int(kept), "budgetBytes": int(job.cache.budget)}
            meta.update(aovs.get("header", {}))
            notes = list(aovs.get("notes", ())) + [n for n in job.cache.notes if n not in said]
            if notes:
                meta["notes"] = notes
            for note in notes:
                if note not in said:
                    said.add(note)
                    _say(f"sylva render: note: {note}")
            standard = imageio.camera_attributes(scene.camera, fps, frame)
            for pattern, vars_ in _outputs(args, scene):
                path = Path(framespec.expand(pattern, frame))
                writer.submit(lambda path=path, vars_=vars_, meta=meta, standard=standard, aovs=aovs:
                              _write_frame(path, aovs, vars_, meta, standard, deep, args))
                written.append(path)
                if deep:
                    written.append(deep_name(path))
        ok = True
    finally:
        writer.close(wait=ok)
        progress.close()
        session.close()
        warm.stop_all()          # a background compile that no frame waited for (a job that stopped)
    return written
