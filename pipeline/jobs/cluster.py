"""`sylva render --scheduler tcp://HOST:8786`: a shot as tasks on a Dask cluster.

What the client does, in order (the farm contract, README "The farm"):
1. Checks everything a local render checks (render.check_job) before submitting.
2. What the shot needs once before any frame, as the delegate gives it
   (delegate.shot_tasks): for impostors one bake task per tree asset, keyed
   `sylva-bake-<asset>-<content hash>` (the hash of everything the bake
   depends on, bakecache): clients rendering the same shot at once share a
   bake in flight, and a bake that is current is only verified. All of them
   finish before any frame task starts, so no frame task bakes.
3. Frames: one task per chunk of `--chunk` consecutive frames, each a local
   `render_frames` on its worker, so the worker's shot (bakes, cards, shadow
   maps) or light pass stays loaded over the chunk's frames. Chunk keys name
   the stage and frames (`sylva-frames-<stage>-<first>-<last>-<hash>`).
4. A lost worker (killed, out of memory): Dask gives its chunk to another
   worker, and the nanny restarts the process. Every file is written under a
   temporary name and renamed, so a killed chunk leaves no half-written frame;
   its temporaries are removed by the next write into that folder (their
   process is gone). A chunk rendered twice writes the same bytes.
5. A task that fails on bad input (an animated value gone wrong at frame 40,
   a field file a worker cannot read) stops the shot: the other chunks are
   cancelled, the frames already written stay, and the input's own one-line
   message is the error (InputError crosses the wire as itself).
Workers need sylva installed and the stage, bake and output folders at the
same paths (a shared filesystem).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import sys
import threading
from pathlib import Path

from sylva.errors import InputError
from sylva.tools import checks

CHUNKS_PER_WORKER = 1        # --chunk auto: one chunk a worker, the fastest measured (benchmarks/farm.py)


def _absolute(args) -> dict:
    """The job as a chunk task gets it: paths absolute, no scheduler or chunking of its own, quiet."""
    d = dataclasses.asdict(args)
    for key in ("stage", "output", "bake_dir", "emit_dir"):
        if d.get(key):
            d[key] = os.path.abspath(str(d[key]))
    d["scheduler"] = None
    d["chunk"] = None          # a chunk task renders its frames here, in one piece
    d["quiet"] = True
    return d


class WorkerCache:
    """What a worker process keeps between the chunks it renders: the
    delegate's cache (the volume's light, made for the trees a frame sees and
    keyed by the content it depends on, so a chunk of a changed stage or of
    another shot makes its own and replaces it: one forest's light at a time).
    Without it every chunk of a shot made the light again (the sample forest
    at --quality preview: ~50 s a chunk for frames of a fraction of a second).
    One chunk at a time uses it: a chunk running beside it on another thread
    of the same worker gets a cache of its own."""

    def __init__(self):
        self._lock = threading.Lock()
        self._caches: dict = {}     # delegate -> sylva.cache.Cache

    def run(self, delegate: str, job):
        """job(cache) with this worker's cache for the delegate, or a fresh one while it is in use."""
        if not self._lock.acquire(blocking=False):
            return job(None)
        try:
            kept = self._caches.get(delegate)
            if kept is None:
                from sylva.cache import Cache

                kept = self._caches[delegate] = Cache()
            if len(self._caches) > 1:       # another delegate's light is not kept beside it
                self._caches = {delegate: kept}
            return job(kept)
        finally:
            self._lock.release()


WORKER_CACHE = WorkerCache()


def _chunk_task(argd: dict, frames: list[float]) -> list[str]:
    from sylva.jobs import render

    args = render.RenderJob.of({**argd, "frames": ",".join(f"{f:g}" for f in frames)})
    stage, frames, method, out_dir = render.check_job(args)
    return WORKER_CACHE.run(method, lambda cache: [str(p) for p in render.render_frames(
        args, stage, frames, method, out_dir, delegate_cache=cache)])


def chunks(frames: list[float], size: int) -> list[list[float]]:
    """Consecutive frames in chunks of `size` (the last may be shorter)."""
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def chunk_size(spec, n_frames: int, n_workers: int) -> int:
    """--chunk: a whole number of frames, or auto: CHUNKS_PER_WORKER chunks a
    worker. Each chunk pays its job's setup once (the impostor's packing, bake
    reads and shadow maps: about 5 s at the sample forest, 12 s before the ground's
    sky maps were kept beside the bakes; the reference's light
    pass once a worker process), so fewer, longer chunks were fastest on the
    sample; smaller ones balance uneven workers and lose less to a lost one."""
    size = checks.chunk(spec)
    if size is None:
        return max(1, math.ceil(n_frames / (CHUNKS_PER_WORKER * max(1, n_workers))))
    return size


def _chunk_key(argd: dict, frames: list[float]) -> str:
    what = repr(sorted((k, repr(v)) for k, v in argd.items())).encode()
    return (f"sylva-frames-{Path(argd['stage']).stem}-{frames[0]:g}-{frames[-1]:g}-"
            f"{hashlib.sha256(what).hexdigest()[:16]}")


def connect_seconds() -> float:
    """How long a scheduler may take to answer (SYLVA_SCHEDULER_TIMEOUT, default 15 s)."""
    text = os.environ.get("SYLVA_SCHEDULER_TIMEOUT", "15")
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= 3600):
        raise InputError(f"SYLVA_SCHEDULER_TIMEOUT={text!r}: seconds, above 0 and at most 3600")
    return value


def _connect(client_type, address: str):
    """A Client of the scheduler at address, or an InputError once connect_seconds()
    (plus a grace of 5 s) pass without an answer: Dask bounds the TCP connect, not
    a peer that accepts the connection and then says nothing, which would
    otherwise hang the job for ever. The attempt runs in a daemon thread, so a
    silent peer leaves nothing behind when the process exits."""
    seconds = connect_seconds()
    box: dict = {}

    def attempt():
        try:
            box["client"] = client_type(address, timeout=f"{seconds:g}s")
        except BaseException as exc:      # handed to the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=attempt, name="sylva-scheduler-connect", daemon=True)
    thread.start()
    thread.join(seconds + 5.0)
    if thread.is_alive():
        raise InputError(f"--scheduler {address}: no Dask scheduler answered within {seconds + 5:g} s (something "
                         "there accepts connections and says nothing; SYLVA_SCHEDULER_TIMEOUT sets the wait)")
    if "error" in box:
        raise box["error"]
    return box["client"]


def render(args, frames, method, out_dir: Path) -> list[Path]:
    """args: render.RenderJob."""
    from distributed import Client, as_completed

    try:
        client = _connect(Client, args.scheduler)
    except InputError:
        raise
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {args.scheduler}: cannot reach the Dask scheduler ({exc})") from exc
    except Exception as exc:   # something answered, not in Dask's protocol (a garbage length is a MemoryError)
        raise InputError(f"--scheduler {args.scheduler}: what answers there is not a Dask scheduler "
                         f"({type(exc).__name__})") from exc
    argd = _absolute(args)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    with client:
        n_workers = len(client.scheduler_info().get("workers", {}))
        size = chunk_size(getattr(args, "chunk", None), len(frames), n_workers)
        # what the shot needs once before any frame (the impostors' bakes), as tasks of their own
        from sylva import registry
        from sylva.jobs import render as render_mod
        from sylva.scene import scene_index

        stage = scene_index.open_stage(args.stage)
        job = render_mod.delegate_job(args, stage, frames, method, out_dir)
        tasks = [client.submit(t.fn, *t.args, key=t.key, pure=False) for t in registry.delegate(method).shot_tasks(job)]
        for fut in as_completed(tasks):
            say(fut.result())
        todo = chunks(list(frames), size)
        sizes = {client.submit(_chunk_task, argd, c, key=_chunk_key(argd, c), pure=False): len(c) for c in todo}
        futures = list(sizes)
        written, done = [], 0
        try:
            for fut in as_completed(futures):
                written.extend(Path(p) for p in fut.result())
                done += sizes[fut]
                if not args.quiet:
                    print(f"ALF_PROGRESS {int(100 * done / len(frames))}%", file=sys.stderr, flush=True)
        except BaseException:
            client.cancel(futures)       # the frames already written stay
            raise
    return sorted(written)
