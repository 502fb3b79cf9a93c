"""Where numba's compile time goes: per kernel and per specialisation.

Runs sylva commands in this process with an empty numba cache (a temporary
NUMBA_CACHE_DIR) and records every numba compile event: the dispatcher, its
argument types, the wall time inclusive of the kernels it compiled inside it
(callees, inlined helpers) and exclusive of them. Then it runs the same
commands again in a fresh process on the now-warm cache, which is what a
second run on the machine pays (loading the cached machine code).

    python benchmarks/compile.py [--jobs render,volume,bake] [--out results/compile.json]

Prints a table sorted by exclusive time and writes JSON. Each job runs on a
private copy of the sample stages, so nothing under sample_stages/ changes.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent

JOBS = {
    # what `make render` runs: the impostor method, baking the eight trees first
    "render": ["render", "{stages}/forest.usda", "--frames", "1", "--res", "320", "180", "-o", "{out}/f.####.exr"],
    # the reference renderer
    "volume": ["render", "{stages}/single_tree.usda", "--method", "volume", "--res", "64", "64",
               "-o", "{out}/v.####.exr"],
    # the auto method (volume trees and impostors composited)
    "auto": ["render", "{stages}/forest.usda", "--frames", "80", "--method", "auto", "--res", "160", "90",
             "-o", "{out}/a.####.exr"],
}


def _child(jobs: list[str], cache: str, out_json: str) -> None:
    """In a fresh interpreter: run the jobs, recording compile events. Unless
    SYLVA_BACKGROUND_COMPILE is set, every kernel compiles here, where its
    events are seen (no background compile: tools/warm)."""
    os.environ["NUMBA_CACHE_DIR"] = cache
    os.environ.setdefault("SYLVA_BACKGROUND_COMPILE", "0")
    from numba.core import event as ev

    stack: list[list] = []
    records: list[dict] = []

    class Listener(ev.Listener):
        def on_start(self, event):
            stack.append([event, time.perf_counter(), 0.0])

        def on_end(self, event):
            _, t0, children = stack.pop()
            dt = time.perf_counter() - t0
            if stack:
                stack[-1][2] += dt
            d = event.data["dispatcher"]
            f = d.py_func
            records.append({"kernel": f"{f.__module__.replace('sylva.', '')}.{f.__qualname__}",
                            "args": ", ".join(str(a) for a in event.data["args"]),
                            "inclusive_s": dt, "exclusive_s": dt - children, "depth": len(stack)})

    ev.register("numba:compile", Listener())
    import sylva.cli

    work = Path(tempfile.mkdtemp(prefix="sylva-compile-"))
    try:
        shutil.copytree(REPO / "sample_stages", work / "stages",
                        ignore=shutil.ignore_patterns("bake", "emit", "render", ".sylva-cache"))
        (work / "out").mkdir()
        timings = {}
        for job in jobs:
            argv = [a.format(stages=work / "stages", out=work / "out") for a in JOBS[job]]
            n0, t0 = len(records), time.perf_counter()
            rc = sylva.cli.main(argv)
            timings[job] = {"seconds": time.perf_counter() - t0, "rc": rc,
                            "compile_s": sum(r["exclusive_s"] for r in records[n0:])}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    Path(out_json).write_text(json.dumps({"jobs": timings, "records": records}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default="render,volume,auto")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "compile.json")
    ap.add_argument("--child", nargs=3, metavar=("JOBS", "CACHE", "JSON"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.child[0].split(","), a.child[1], a.child[2])
        return 0
    jobs = a.jobs.split(",")
    cache = tempfile.mkdtemp(prefix="sylva-numba-")
    runs = {}
    try:
        # empty cache, then the cache that run filled; then an empty cache again with the
        # blend kernels compiled in a background process (what a first render does:
        # tools/warm), whose compile events the job does not see
        for label in ("cold", "warm", "cold_background"):
            if label == "cold_background":
                shutil.rmtree(cache, ignore_errors=True)
                cache = tempfile.mkdtemp(prefix="sylva-numba-")
            with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as tf:
                path = tf.name
            env = dict(os.environ, SYLVA_BACKGROUND_COMPILE="1" if label == "cold_background" else "0")
            t0 = time.perf_counter()
            subprocess.run([sys.executable, __file__, "--child", ",".join(jobs), cache, path], check=True, env=env)
            runs[label] = json.loads(Path(path).read_text()) | {"process_s": time.perf_counter() - t0}
            os.unlink(path)
    finally:
        shutil.rmtree(cache, ignore_errors=True)

    per: dict[str, dict] = {}
    for r in runs["cold"]["records"]:
        k = per.setdefault(r["kernel"], {"kernel": r["kernel"], "specialisations": 0, "exclusive_s": 0.0,
                                         "top_level_inclusive_s": 0.0, "signatures": []})
        k["specialisations"] += 1
        k["exclusive_s"] += r["exclusive_s"]
        if r["depth"] == 0:
            k["top_level_inclusive_s"] += r["inclusive_s"]
        k["signatures"].append({"args": r["args"], "exclusive_s": round(r["exclusive_s"], 3)})
    table = sorted(per.values(), key=lambda k: -k["exclusive_s"])
    total = sum(k["exclusive_s"] for k in table)
    print(f"{'kernel':52s} {'spec':>4s} {'excl s':>8s} {'incl s':>8s}")
    for k in table:
        if k["exclusive_s"] >= 0.5:
            print(f"{k['kernel'][:52]:52s} {k['specialisations']:4d} {k['exclusive_s']:8.1f} "
                  f"{k['top_level_inclusive_s']:8.1f}")
    print(f"compile, all kernels: {total:.1f} s in {sum(k['specialisations'] for k in table)} specialisations")
    for label in ("cold", "warm", "cold_background"):
        for job, t in runs[label]["jobs"].items():
            print(f"{label:15s} {job:8s} {t['seconds']:7.1f} s (compiling here {t['compile_s']:6.1f} s), rc {t['rc']}")
        print(f"{label:15s} process  {runs[label]['process_s']:7.1f} s")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"jobs": jobs, "kernels": table, "total_compile_s": total,
                                 "runs": {k: {"jobs": v["jobs"], "process_s": v["process_s"]}
                                          for k, v in runs.items()}}, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
