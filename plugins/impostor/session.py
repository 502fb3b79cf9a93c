"""The impostor delegates' render sessions (the delegate contract, sylva/delegate.py).

A session bakes what the shot's camera path needs when the bake is stale
(over the whole path, so the chunks of one shot share it), then renders frame
by frame in memory (shot.Shot). The auto delegate's session is the same with
its request (the error budget and the fitted error model) choosing each
tree's form per frame. A bake that does not decode, whatever its hashes say,
is made again, once, with a note.
"""
from __future__ import annotations

import time
from pathlib import Path

from sylva.delegate import Job, Task
from sylva.errors import InputError
from sylva.io import files


def bake_dir_of(job: Job) -> Path:
    return Path(job.bake_dir) if job.bake_dir else Path(job.out_dir) / "bake"


def _path_frames(job: Job) -> str:
    """The frames a bake covers: the stage's whole camera path and the job's own."""
    from sylva.jobs import bake as bake_mod

    return ",".join(f"{f:g}" for f in sorted({*bake_mod.frames_of(job.stage, None), *job.frames}))


def check(job: Job, scene) -> None:
    """Before any work: every prototype's asset name makes a file name, and deep
    samples are composited by depth."""
    for g in scene.prototypes:
        files.check_name(g.asset, f"{g.root} assetInfo name")
    if job.deep and job.settings.get("depth_sort") is False:
        raise InputError("--deep: texels must be composited by their own depth (not -s depth_sort=false)")
    from sylva.method.demand import texels_per_voxel

    texels_per_voxel(scene.forest)          # the bake's tile cap, before the bake
    scale = float(job.settings.get("resolution_scale", 1.0))
    if job.deep and scale != 1.0:
        raise InputError(f"--deep: a deep pixel holds one camera ray's samples; -s resolution_scale={scale:g} "
                         "must be 1")


def bake_resolution(job: Job):
    """The resolution whose pixels the bake's tiles are sized for: the job's
    (None: the stage's), scaled by resolution_scale, the size the frames are
    rendered at (a bake for the full size would hold texels no frame reads)."""
    scale = float(job.settings.get("resolution_scale", 1.0))
    if scale == 1.0:
        return job.resolution
    from sylva.render.volume import scaled_size
    from sylva.scene import scene_index

    if job.resolution is not None:
        width, height = job.resolution
    else:
        cam = scene_index.read_cameras(job.stage, [job.frames[0]], camera=job.camera, settings=job.render_settings)[0]
        width, height = cam.width, cam.height
    return scaled_size(int(width), int(height), scale)


def bake(job: Job, say) -> tuple[Path, float]:
    """Bake the shot when stale; (bake folder, seconds)."""
    from sylva.jobs import bake as bake_mod

    folder = bake_dir_of(job)
    t0 = time.perf_counter()
    bake_mod.bake(job.stage_path, _path_frames(job), bake_dir=folder, camera=job.camera,
                  resolution=bake_resolution(job), settings=job.render_settings, out=lambda m: say(f"bake: {m}"),
                  stage=job.stage, error_budget=job.settings.get("budget"), method=job.method)
    return folder, time.perf_counter() - t0


def _bake_task(stage_path: str, frames_spec: str, asset: str, bake_dir: str, camera, resolution, settings,
               method: str, budget) -> str:
    from sylva.jobs import bake as bake_mod

    results = bake_mod.bake(stage_path, frames_spec, assets=[asset], bake_dir=bake_dir, camera=camera,
                            resolution=resolution, settings=settings, out=lambda m: None, method=method,
                            error_budget=budget)
    return f"bake: {asset}: " + ("baked" if results and results[0].baked else "up to date")


def shot_tasks(job: Job) -> list[Task]:
    """One bake task per tree asset, keyed `sylva-bake-<asset>-<content hash>`
    (the hash of everything the bake depends on, as the bake computes it):
    clients rendering the same shot at once share a bake in flight."""
    from sylva.jobs import bake as bake_mod

    spec = _path_frames(job)
    budget = job.settings.get("budget")
    folder = bake_dir_of(job)
    resolution = bake_resolution(job)
    keys = bake_mod.asset_keys(job.stage, bake_mod.frames_of(job.stage, spec), bake_dir=folder, camera=job.camera,
                               resolution=resolution, settings=job.render_settings, method=job.method,
                               error_budget=budget)
    args = (str(Path(job.stage_path).resolve()), spec)
    return [Task(f"sylva-bake-{asset}-{digest[:24]}", _bake_task,
                 (*args, asset, str(folder), job.camera, resolution, job.render_settings, job.method, budget))
            for asset, digest in keys.items()]


def shot_of(job: Job, bake_dir: Path, auto: bool = False):
    """The in-memory render job (shot.Shot) of a job over a current bake (the
    stage gets the bake overlay in its session layer); auto: with the auto
    method's request (the budget, the fitted error model)."""
    from sylva.jobs import emit as emit_mod

    from .shot import Shot

    rest = {k: v for k, v in job.settings.items() if k not in ("mode", "lod", "budget")}
    request = None
    if auto:
        from sylva.method import auto as method_auto

        budget = job.settings["budget"]
        request = lambda scene: method_auto.Request(budget, method_auto.ErrorModel.load())  # noqa: E731
    return Shot(job.stage_path, bake_dir, emit_dir=Path(job.emit_dir) if job.emit_dir else Path(job.out_dir) / "emit",
                camera=job.camera, resolution=job.resolution, settings=job.render_settings,
                lod_target=job.settings["lod"], mode="blend" if auto else job.settings["mode"],
                write_emit=job.write_emit, say=job.say, delegate_settings=rest, auto=request, cache=job.cache,
                stage=emit_mod.open_with_bake(job.stage_path, bake_dir, job.stage))


class Session:
    """A render job's frames through the impostors: the bake, then shot.Shot.
    auto: the auto delegate's (its request made from the first frame's scene)."""

    def __init__(self, job: Job, auto: bool = False):
        from sylva.tools import warm

        from . import background_kernels

        self.job, self.auto = job, auto
        self.say = job.say
        self.mode = "blend" if auto else job.settings["mode"]
        self._healed = False       # a broken bake is made again once a session
        warm.start(background_kernels(self.mode), None if job.quiet else self.say)   # on the other core
        try:
            self.bake_dir, self.bake_seconds = bake(job, self.say)
            self.shot = self._open()
        except BaseException:
            warm.stop_all()
            raise

    def _open(self):
        return shot_of(self.job, self.bake_dir, self.auto)

    def render(self, frame: float, progress=None) -> dict:
        from sylva.io import bakecache
        from sylva.jobs import emit as emit_mod

        try:
            aovs, timings = self.shot.render(frame, progress, deep=self.job.deep)
        except emit_mod.BrokenBake as exc:
            if self._healed:
                raise
            self._healed = True      # a bake that does not decode, whatever its hashes say: made again, once
            self.say(f"sylva render: note: the bake of {exc.asset!r} does not decode ({exc.why}): baking it again")
            bakecache.discard(exc.paths)
            self.bake_dir, more = bake(self.job, self.say)
            self.bake_seconds += more
            self.shot = self._open()
            aovs, timings = self.shot.render(frame, progress, deep=self.job.deep)
        stats = dict(aovs.get("stats", {}))
        header = {"impostorMode": self.mode}
        if self.auto:
            header["auto"] = {k: stats.pop(k) for k in list(stats) if k.startswith("auto_")}
        # the bake ran once for all the job's frames: each frame carries a share
        timings["bake_seconds"] = self.bake_seconds / max(1, len(self.job.frames))
        scene = self.shot.last_scene
        return {**aovs, "stats": {**stats, **timings}, "header": header, "scene": scene,
                "notes": tuple(scene.notes) + tuple(aovs.get("notes", ()))}

    def close(self) -> None:
        from sylva.tools import warm

        warm.stop_all()
