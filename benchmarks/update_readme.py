"""Write the benchmark figures of benchmarks/results/*.json into README.md.

    .venv/bin/python benchmarks/update_readme.py      (make bench runs it last)

Replaces the text between the `figures:start` and `figures:end` markers.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- figures:start -->", "<!-- figures:end -->"
A_START, A_END = "<!-- accuracy:start -->", "<!-- accuracy:end -->"


def accuracy() -> str:
    """The table of benchmarks/results/accuracy.json (the reference against Mitsuba 3)."""
    a = json.loads((ROOT / "benchmarks" / "results" / "accuracy.json").read_text())
    rows = []
    for name, r in a["volumes"].items():
        terms = [t for t in ("sun", "dome", "ground", "gdome", "tdome", "gtdome") if t in r]
        cells = " | ".join(f"{100 * r[t]['rel_rmse']:.2f}% ({r[t]['mean_ratio']:.3f})" for t in terms)
        renders = [t for t in ("sun", "dome", "ground", "tdome") if t in r]
        secs = sum(r[t]["sylva_seconds"] for t in renders)
        msecs = sum(r[t]["mitsuba_seconds"] for t in renders)
        rows.append(f"| {name} | {cells} | {r['ground_over_volume']:.4f} | {secs:.1f} s / {msecs:.0f} s |")
    mitsuba_min = sum(r[t]["mitsuba_seconds"] for r in a["volumes"].values()
                      for t in ("sun", "dome", "ground", "tdome") if t in r) / 60
    textured = all("tdome" in r for r in a["volumes"].values())
    head = ("| volume | sun on the trees | dome on the trees | ground under the sun | ground under the dome | "
            + ("textured dome on the trees | ground under the textured dome | " if textured else "")
            + "ground / volume | seconds, Sylva / Mitsuba |")
    rule = "|---" * (head.count("|") - 1) + "|"
    given = {k: v for k, v in a["settings"].items() if k != "subsamples"}
    given = f" --settings '{json.dumps(given)}'" if given else ""
    return f"""
`benchmarks/accuracy.py` (Mitsuba {a['mitsuba']} `{a['variant']}`, {a['res']}x{a['res']}, {a['spp']} spp twice;
Sylva's default settings with {a['settings']}): systematic relative RMSE beyond Mitsuba's own noise (mean ratio Sylva / Mitsuba).
Made by `.venv/bin/python benchmarks/accuracy.py --res {a['res']} --spp {a['spp']}{given}`
({mitsuba_min:.0f} min of Mitsuba in that run; `--mitsuba-cache DIR` keeps its images for the next run).

{head}
{rule}
{chr(10).join(rows)}

![Sylva | Mitsuba 3 | 4x difference, sun + dome, per volume](benchmarks/results/accuracy.png)
"""


S_START, S_END = "<!-- scale:start -->", "<!-- scale:end -->"


def scale() -> str:
    """The table and chart of benchmarks/results/scale.json (cost against forest size)."""
    s = json.loads((ROOT / "benchmarks" / "results" / "scale.json").read_text())
    rows = []
    for r in s["forests"]:
        imp, ref = r["impostor"], r.get("volume")
        counts = "; ".join(f"{v.get('drawn', '?')} / {v.get('culled', '?')}" for v in imp["frames"].values())
        if ref:
            lit = "; ".join(f"{v['lit_new']} / {v['sky_tiles']}" for v in ref["frames"].values())
            ref_cells = (f"{ref['mean_seconds']:.2f} s | {ref['light_seconds']:.0f} s | {lit} | "
                         f"{ref['peak_rss_mb']:.0f} MB")
        else:
            ref_cells = "not run | not run | - | -"
        rows.append(f"| {r['trees']:,} | {r['bake']['bake_seconds']:.0f} s, {r['bake']['bake_bytes'] / 1e6:.1f} MB | "
                    f"{imp['mean_seconds'] * 1000:.0f} ms | {counts} | {imp['once_seconds']:.1f} s | "
                    f"{imp['peak_rss_mb']:.0f} MB | {ref_cells} |")
    frames = ", ".join(f"{f:g}" for f in s["frames"])
    dated = [r for r in s["forests"] if "measured" in r]
    measured = ""
    if dated and len(dated) < len(s["forests"]):      # scale.py --update re-measured some forests
        measured = " (" + "; ".join(f"{r['trees']:,} trees re-measured {r['measured']}" for r in dated) + \
            ", the other rows in the run before)"
    elif dated:
        measured = f" (measured {min(r['measured'] for r in dated)} to {max(r['measured'] for r in dated)})"
    return f"""
`benchmarks/scale.py`{measured}, {s['resolution'][0]}x{s['resolution'][1]}, frames {frames} of the sample's camera path over
forests of N trees: the impostor takes {s['impostor_time_ratio']:.2f}x the time a frame and
{s['impostor_rss_ratio']:.2f}x the peak RSS at {s['forests'][-1]['trees']:,} trees as at {s['forests'][0]['trees']:,}
(targets: at most {s['targets']['impostor_time_ratio']:g}x and {s['targets']['impostor_rss_ratio']:g}x).

The reference makes the light of what each frame can see (the trees its rays can
reach, the ground's sky-map tiles they hit), so "trees lit / tiles" counts, frame by
frame, the trees newly lit and the tiles made so far; its "a frame" is the scene and
camera pass, its light the sum over the frames. Its dome: `sky_shadows` {_scale_dome(s)}.

| trees | bake (once) | impostor a frame | drawn / culled (each frame) | impostor once (job, first frame) | impostor peak RSS | reference a frame | reference light (all frames) | trees lit / tiles (each frame) | reference peak RSS |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

![Seconds a frame against trees, log-log, both methods](benchmarks/results/scale.png)
"""


def _scale_dome(s) -> str:
    """How the scale run's reference lit the dome: rows measured before scale.py
    recorded it were rendered with grid, the default then."""
    modes = sorted({r["volume"].get("sky_shadows", "grid") for r in s["forests"] if "volume" in r})
    text = " / ".join(modes)
    if "grid" in modes:
        text += " (the fast preview, the default when measured; the default is now hybrid, `make bench-scale` re-measures)"
    return text


F_START, F_END = "<!-- farm:start -->", "<!-- farm:end -->"


def farm() -> str:
    """The table of benchmarks/results/farm.json (the same shot here and on a Dask cluster)."""
    f = json.loads((ROOT / "benchmarks" / "results" / "farm.json").read_text())
    rows = []
    for method, runs in f["methods"].items():
        for r in runs:
            where = "here, one process" if r["where"] == "local" else (
                f"{r['workers']} worker(s), {r['numba_threads']} thread(s) each, chunks of {r['chunk']}"
                + (" (auto)" if r.get("chunk_option") == "auto" else ""))
            rows.append(f"| {'impostor' if method == 'impostor' else 'reference'} | {where} | {r['seconds']:.1f} s | "
                        f"{r['frames_per_minute']:.1f} | {r['ratio_to_local']:.2f}x |")
    best = f.get("fastest_chunk_2_workers")
    when = "; ".join(f"{m} {t}" for m, t in f.get("measured", {}).items())
    return f"""
`benchmarks/farm.py`: frames {f['frames']} of the sample forest at {f['resolution'][0]}x{f['resolution'][1]}, the whole
command timed, on this machine's {f['cores']} cores (the workers share them){'' if best is None else
f"; fastest impostor chunk on 2 workers: {best} frames"}{'' if not when else f" (measured {when})"}

| method | where | seconds | frames a minute | throughput against here |
|---|---|---|---|---|
{chr(10).join(rows)}
"""


M_START, M_END = "<!-- errormodel:start -->", "<!-- errormodel:end -->"


def error_model() -> str:
    """The auto method's fitted error model and its held-out predictions (error_model.json)."""
    e = json.loads((ROOT / "benchmarks" / "results" / "error_model.json").read_text())
    m, r = e["model"], e["report"]
    a = ", ".join(f"{v:.4f}" for v in m["a"])
    cases = "\n".join(
        f"| {c['distance']:g} | {c['azimuth']:g} | {c['elevation']:g} | {c['share']:.3f} | "
        + " | ".join(f"{c[f'f{k}']:.3f} ({c['predicted'][k]:.3f})" for k in range(3)) + f" | {c['volume_f']:.3f} |"
        for c in e["cases"] if c["held_out"])
    frames = ", ".join(f"{x['frame']:g}: {x['measured']:.3f} ({x['predicted']:.3f})" for x in e["frames"]
                       if x["held_out"])
    return f"""
`benchmarks/error_model.py`, {r['resolution'][0]}x{r['resolution'][1]}: f(d, k, w) = a_k + b d^-p + c w with a =
({a}), b = {m['b']:.4f}, p = {m['p']:.2f}, c = {m['c']:.4f} (w: cells off the nearest baked direction); the
volume part's error over its disc v = {m['v']:.4f}; the pixels no disc covers g = {m['g']:.4f}; a forest's tree
pixels err crowd = {m['crowd']:.3f} times a lone tree's; the volume part's cost per screen share
{m['volume_cost']:.1f}x the impostor's. Fitted on {r['fit_cases']} cases of the oak (k = 0, 1, 2: LOD targets 1,
0.5, 0.25) and, for crowd, the forest frames {', '.join(f'{x:g}' for x in r['fit_frames'])}; held out (a lone
tree's prediction in brackets):

| distance (radii) | azimuth | elevation | screen share | FLIP over the disc, k = 0 (predicted) | k = 1 | k = 2 | volume part |
|---|---|---|---|---|---|---|---|
{cases}

Held-out cases: mean absolute error of the prediction {r['held_out_case_abs_error_mean']:.4f} (max
{r['held_out_case_abs_error_max']:.4f}). Held-out forest frames, measured FLIP of the blend impostor (predicted):
{frames}; mean absolute error {r['held_out_frame_abs_error_mean']:.4f} (max {r['held_out_frame_abs_error_max']:.4f}).
At frame 80 trees stand nearer than two radii, where f extrapolates: the prediction errs high, so such trees
become volumes sooner.
"""


P_START, P_END = "<!-- papertables:start -->", "<!-- papertables:end -->"


def paper_tables() -> str:
    """The paper's Table 1, Table 2, sections 6.1 and 6.2 beside Sylva's (paper_tables.json)."""
    t = json.loads((ROOT / "benchmarks" / "results" / "paper_tables.json").read_text())
    t1 = "\n".join(
        f"| {n} ({r['view_texture_texels_across']:.0f} texels) | {r['paper_prepass_seconds'] * 1000:.1f} ms | "
        f"{r['paper_render_seconds'] * 1000:.1f} ms | {r['paper_total_seconds'] * 1000:.1f} ms | "
        f"{r['blend_total_seconds'] * 1000:.1f} ms | {r['volume_seconds'] * 1000:.1f} ms | "
        f"**{r['speedup_paper']:.1f}x** / {r['speedup_blend']:.1f}x | {r['paper_speedup']:.1f}x |"
        for n, r in zip(("Ds", "2Ds", "4Ds"), t["table_1"]))
    t2 = "\n".join(
        f"| {r['distance']} | {r['measured_kb']['prepass_four_tiles']:.0f} / {r['measured_kb']['prepass_all_tiles']:.0f}"
        f" | {r['computed_kb_one_byte_a_channel']['prepass']:.0f} | {r['paper_kb']['prepass']} | "
        f"{r['measured_kb']['render_view_texture']:.0f} | {r['computed_kb_one_byte_a_channel']['render']:.0f} | "
        f"{r['paper_kb']['render']} | {r['measured_kb']['volume_grid']:.0f} + light {r['measured_kb']['volume_light']:.0f}"
        f" | {r['computed_kb_one_byte_a_channel']['volume']:.0f} | {r['paper_kb']['volume']} |" for r in t["table_2"])
    s61 = ", ".join(f"{r['azimuth']:g}: {r['paper_flip']:.3f} / {r['blend_flip']:.3f} (contrast "
                    f"{r['paper_contrast_ratio']:.2f} / {r['blend_contrast_ratio']:.2f})" for r in t["section_6_1"])
    f = t["section_6_2"]
    return f"""
`benchmarks/paper_tables.py` ({t['tree']}, {t['resolution'][0]}x{t['resolution'][1]}, median of {t['repeats']};
Sylva's pre-pass is the paper mode's view-texture synthesis; the volume time is the reference's camera pass, its
light apart):

| Table 1 | pre-pass | render | total (paper mode) | blend mode | volume rendering | volume / total (paper mode / blend) | the paper's ratio |
|---|---|---|---|---|---|---|---|
{t1}

| Table 2 (KB) | pre-pass measured (four tiles / all the tree's) | computed, 1 byte a channel | paper | view texture measured (float) | computed | paper | volume measured (float grid + light) | computed | paper |
|---|---|---|---|---|---|---|---|---|---|
{t2}

Section 6.1 (Ds, elevation 15), FLIP against the reference, paper mode / blend, per azimuth: {s61}.
Section 6.2, the sample forest frame {f['frame']:g} at 1280x720: volume rendering {f['volume_seconds']:.1f} s (its light
{f['volume_light_seconds']:.1f} s apart), paper mode {f['paper_seconds']:.2f} s ({f['paper_ratio']:.0f}x, FLIP
{f['paper_flip']:.3f}), blend {f['blend_seconds']:.2f} s ({f['blend_ratio']:.0f}x, FLIP {f['blend_flip']:.3f}); the
paper: 30.5 s against 90.8 s ({f['paper_reported_ratio']:.1f}x).
"""


C_START, C_END = "<!-- compile:start -->", "<!-- compile:end -->"


def compile_times() -> str:
    """The table of benchmarks/results/compile.json (numba's compile time per kernel, empty cache), beside
    compile_before.json (the same jobs at the commit before the kernels were split, when it is there)."""
    res = ROOT / "benchmarks" / "results"
    now = json.loads((res / "compile.json").read_text())
    before = json.loads((res / "compile_before.json").read_text()) if (res / "compile_before.json").exists() else None
    old = {k["kernel"]: k for k in before["kernels"]} if before else {}
    big = [k for k in now["kernels"] if k["exclusive_s"] >= 1.0 or old.get(k["kernel"], {}).get("exclusive_s", 0) >= 1.0]
    for name, k in old.items():           # kernels that are gone or renamed still show what they cost
        if k["exclusive_s"] >= 1.0 and name not in {b["kernel"] for b in big}:
            big.append({"kernel": name, "specialisations": 0, "exclusive_s": 0.0})
    big.sort(key=lambda k: -max(k["exclusive_s"], old.get(k["kernel"], {}).get("exclusive_s", 0.0)))
    rows = []
    for k in big:
        o = old.get(k["kernel"])
        was = f"{o['exclusive_s']:.1f} s ({o['specialisations']})" if o else "-"
        is_ = f"{k['exclusive_s']:.1f} s ({k['specialisations']})" if k["specialisations"] else "-"
        rows.append(f"| `{k['kernel']}` | {was} | {is_} |")
    jobs = []
    for job in now["jobs"]:
        c, w = now["runs"]["cold"]["jobs"][job], now["runs"]["warm"]["jobs"][job]
        bg = now["runs"].get("cold_background", {}).get("jobs", {}).get(job)
        b = before["runs"]["cold"]["jobs"].get(job) if before else None
        bw = before["runs"]["warm"]["jobs"].get(job) if before else None
        jobs.append(f"| `{job}` | {b['seconds']:.0f} s ({b['compile_s']:.0f} s compiling) | " if b else f"| `{job}` | - | ")
        jobs[-1] += f"{c['seconds']:.0f} s ({c['compile_s']:.0f} s compiling) | "
        jobs[-1] += f"{bg['seconds']:.0f} s | " if bg else "- | "
        jobs[-1] += (f"{bw['seconds']:.1f} s | " if bw else "- | ") + f"{w['seconds']:.1f} s |"
    total_b = f"{before['total_compile_s']:.0f} s" if before else "-"
    return f"""
`.venv/bin/python benchmarks/compile.py` runs the jobs below in one process on an empty numba cache, recording
every compile (numba's `numba:compile` events; a kernel's own time, without the helpers it compiles inside it),
then again in a fresh process on the cache that run filled. Kernels that compile in 1 s or more, with their
specialisations in brackets; before: the same run at ee93a53, before the parallel kernels' loop bodies became
tile functions taking borrowed arrays (`kernels/__init__`; one run each, on this shared 2-core machine). Then a third run on an empty
cache as a first render runs: the blend kernels compile in a background process while the job bakes
(`pipeline/tools/warm.py`). The jobs' cache-filled times include their bakes (eight trees for `render`) and bake loads:

| kernel | before | now |
|---|---|---|
{chr(10).join(rows)}
| all kernels | {total_b} | {now['total_compile_s']:.0f} s |

| job (see `JOBS` in the script) | empty cache, before | empty cache, now | empty cache, background compile | cache filled, before | cache filled, now |
|---|---|---|---|---|---|
{chr(10).join(jobs)}
"""


FR_START, FR_END = "<!-- frontier:start -->", "<!-- frontier:end -->"
FH_START, FH_END = "<!-- frontier-headline:start -->", "<!-- frontier-headline:end -->"
STAGE_ORDER = ("forest", "large", "detailed")


def _frontier():
    path = ROOT / "benchmarks" / "results" / "frontier.json"
    return json.loads(path.read_text()) if path.exists() else None


def _point_cmd(p: dict) -> str:
    """How a user asks for a point: its sylva render options and the forest's attributes."""
    parts = ["--method volume" if p["family"] == "volume" else f"--method {p['family']}"]
    parts += [k if v is None else f"{k} {v}" for k, v in p["args"]]
    parts += [f"-s {k}={v}" for k, v in p["settings"].items()]
    forest = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in p["forest"].items())
    return "`" + " ".join(parts) + "`" + (f" (forest {forest})" if forest else "")


def frontier_headline() -> str:
    """The README's headline: per stage, the best impostor or auto point against the volume frontier at equal FLIP."""
    f = _frontier()
    rows, held = [], []
    for key in STAGE_ORDER:
        h, r = f["headline"].get(key), f["stages"].get(key)
        if not h or not r:
            continue
        beyond = (" (its FLIP is above every volume setting's: against the cheapest, which is also more accurate)"
                  if h["beyond_volume_ladder"] else "")
        if r.get("caveat"):
            held.append(r["what"])
            continue
        rows.append(f"| {r['what']}, {r['resolution']} | {h['point']} | {h['mean_flip']:.3f} | "
                    f"{h['seconds_a_frame']:.2f} s | **{h['per_frame_speedup_vs_volume_frontier']:.2f}x**{beyond} | "
                    f"**{h['shot_speedup_vs_volume_frontier']:.2f}x** | {h['speedup_vs_reference']:.0f}x |")
    return f"""
Speed is measured on a frontier (`benchmarks/frontier.py`, see The frontier under Benchmarks): for each stage
the best impostor or auto setting against the fastest volume setting that reaches the same FLIP (the volume
frontier, log-interpolated between its settings), per frame and for the whole {f['stages'][next(iter(f['stages']))]['shot_frames']}-frame shot end to end (bake,
light, set-up and every frame). Below 1x the cheap volume is faster at that error. The speedup over the
converged reference, which the figures used to divide by, is the last column:

| stage | best impostor/auto point | mean FLIP | seconds a frame | a frame, against the volume at equal FLIP | a shot, end to end, the same | against the converged reference |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}
""" + (f"\nNot in this table, as their runs are preliminary (see each one's caveat under The frontier): "
       f"{'; '.join(held)}.\n" if held else "")


def _peer_table(r: dict) -> str:
    """Blender Cycles' points on a stage (benchmarks/peer_cycles.py), against the
    volume frontier of the same frames."""
    peer = r.get("peers")
    if not peer or not peer["points"]:
        return ""
    frames = ", ".join(f"{x:g}" for x in peer["frames"])
    k120 = f"shot_{r['shot_frames']}_seconds"
    rows = []
    for name, p in sorted(peer["points"].items(), key=lambda kv: kv[1]["seconds_a_frame"]):
        e = p["error"]
        ratio = " / ".join(f"{v:.3f}" for v in e["mean_ratio"])
        rows.append(f"| {name} | {e['mean_flip']:.4f} / {e['max_flip']:.4f} | {ratio} | {p['seconds_a_frame']:.1f} | "
                    f"{p['setup_seconds']:.1f} | {p[k120]:.0f} | {p['volume_frontier_seconds_a_frame_at_flip']:.3f} | "
                    f"{p['per_frame_speedup_vs_volume_frontier']:.4f}x / {p['shot_speedup_vs_volume_frontier']:.4f}x |")
    a = peer.get("against", {})
    volume = "; ".join(f"{v['name']} {v['mean_flip']:.4f}" for v in a.get("volume_on_frames", []))
    first = next(iter(peer["points"].values()))
    which = "those frames" if len(peer["frames"]) > 1 else "that frame"
    return f"""
**Blender Cycles on this stage** (`benchmarks/peer_cycles.py`, `make bench-peer`; {first['renderer']}; measured
{peer['measured']} at {peer['commit']}, against the frontier run of {a.get('frontier_measured', '?')} at
{a.get('frontier_commit', '?')}). The same stage exported from Sylva's scene records: the trees as OpenVDB through
Sylva's VDB writer, Volume Scatter + Volume Absorption for sigma_t = gamma density and albedo = colour, the sun a
Sun lamp of the same irradiance, the dome the world's colour, the ground Diffuse; {peer['model']}. Frames
{frames} (the reference's noise-floor frames; a Cycles frame at 1280x720 takes minutes), so FLIP is over {which}
and so is the volume frontier it is set against (the volume points' FLIP on {which}: {volume}). Colour
ratio: Cycles' mean colour over Sylva's converged reference, per channel (1 where the two models agree; Mitsuba is
the other outside check, under Accuracy). Seconds a frame: Cycles' render of a frame after a one-sample warm-up
frame that takes its scene sync; set-up: the export, Blender's start, the scene build and that warm-up; the
{r['shot_frames']}-frame shot is set-up plus {r['shot_frames']} frames (estimated: Cycles makes nothing once a shot).

| point | FLIP mean / max | colour ratio R / G / B | seconds a frame | set-up s | {r['shot_frames']} frames end to end, s | the volume frontier at that FLIP, s a frame | against the volume frontier, a frame / a shot |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}
"""


def frontier() -> str:
    """Every point of every stage measured by benchmarks/frontier.py, and the --quality presets."""
    f = _frontier()
    out = []
    for key in STAGE_ORDER:
        r = f["stages"].get(key)
        if not r:
            continue
        n_shot = int(r["shot"][1] - r["shot"][0] + 1)
        k24, k120 = r["shot_keys"]
        rows = []
        for name, p in sorted(r["points"].items(), key=lambda kv: (kv[1]["family"] != "volume",
                                                                   kv[1]["seconds_a_frame"])):
            e = p["error"]
            pop = f"{e['popping']:+.4f}" if e.get("popping") is not None else "-"
            est = "*" if p["estimated"] else ""
            on = "yes" if name in r["volume_frontier"] or name in r["other_frontier"] else ""
            rows.append(f"| {name} | {_point_cmd(p)} | {e['mean_flip']:.4f} / {e['max_flip']:.4f} | {pop} | "
                        f"{p['seconds_a_frame']:.3f}{est} | {p['bake_seconds']:.0f} | {p[k24]:.0f}{est} | "
                        f"{p[k120]:.0f}{est} | {p['per_frame_speedup_vs_volume_frontier']:.2f}x / "
                        f"{p['shot_speedup_vs_volume_frontier']:.2f}x | {p['speedup_vs_reference']:.1f}x | {on} |")
        for name, p in sorted(r.get("earlier_points", {}).items(), key=lambda kv: kv[1]["seconds_a_frame"]):
            e = p["error"]
            pop = f"{e['popping']:+.4f}" if e.get("popping") is not None else "-"
            est = "*" if p["estimated"] else ""
            rows.append(f"| {name} (earlier run: {p['commit']}, {p['measured']}) | {_point_cmd(p)} | "
                        f"{e['mean_flip']:.4f} / {e['max_flip']:.4f} | {pop} | {p['seconds_a_frame']:.3f}{est} | "
                        f"{p['bake_seconds']:.0f} | {p[k24]:.0f}{est} | {p[k120]:.0f}{est} | not counted | - | |")
        frames = ", ".join(f"{x:g}" for x in r["error_frames"])
        per_frame = "; ".join(
            f"{name} " + ", ".join(f"{row['flip']:.3f}" for row in p["error"]["rows"])
            for name, p in r["points"].items() if p["family"] != "volume" and "rows" in p["error"])
        peer = _peer_table(r)
        budgets = []
        for name, p in r["points"].items():
            if p["family"] != "auto" or "rows" not in p["error"]:
                continue
            budget = float(dict(p["args"])["--error-budget"])
            flips = [row["flip"] for row in p["error"]["rows"]]
            over = [f_ - budget for f_ in flips if f_ > budget]
            budgets.append(f"{name}: {len(over)} of {len(flips)} error frames over the budget"
                           + (f" ({100 * len(over) / len(flips):.0f}%), by at most {max(over):.4f} FLIP "
                              f"({100 * max(over) / budget:.0f}% of it)" if over else ""))
        over_budget = ("Auto against its budget (frames whose FLIP the error model kept under it): "
                       + "; ".join(budgets) + ".\n\n") if budgets else ""
        caveat = f"\n**Caveat.** {r['caveat']}\n" if r.get("caveat") else ""
        out.append(f"""
**{r['what']}** (`{r['stage']}`, {r['resolution']}; measured {r['measured']} at {r['commit']}, {r['repeats']} shot
runs a point).{caveat} Error frames {frames}; the reference's noise floor (seed 1 against seed 0, frames
{', '.join(f'{x:g}' for x in r['noise_frames'])}): FLIP {r['noise_floor']:.4f} (max {r['noise_floor_max']:.4f}).
\* estimated: not run as a shot, its error run being slower than {r['shot_limit']:g} s a frame (by the consecutive
frame's interval since c3e5b43, by the run's mean before); its error run's frame intervals stand in.

| point | as a user asks for it | FLIP mean / max | popping | seconds a frame | bake s | {n_shot} frames end to end, s | {r['shot_frames']} frames end to end, s | against the volume frontier, a frame / a shot | against the converged reference, a frame | on a frontier |
|---|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

FLIP per error frame ({frames}): {per_frame}.

{over_budget}![The frontier, {r['what']}](benchmarks/results/frontier_{key}.png)
{peer}""")
    q = f["stages"].get("forest", {}).get("points", {})
    presets = []
    for name, label in (("volume", "final"), ("volume preview", "preview"), ("volume draft", "draft")):
        if name in q:
            presets.append(f"`--quality {label}` FLIP {q[name]['error']['mean_flip']:.3f}, "
                           f"{q[name]['seconds_a_frame']:.2f} s a frame")
    quality = ("The volume method's `--quality` presets on the sample forest: " + "; ".join(presets) + ".\n") if presets else ""
    missing = [k for k in STAGE_ORDER if k not in f["stages"]]
    no_peer = [k for k in STAGE_ORDER if k in f["stages"] and "peers" not in f["stages"][k]]
    gaps = ([f"the {' and the '.join(missing)} stage{'s' if len(missing) > 1 else ''} "
             f"(`benchmarks/frontier.py --stages {','.join(missing)}`)"] if missing else []) + \
        ([f"Blender Cycles on the {' and the '.join(no_peer)} stage{'s' if len(no_peer) > 1 else ''} "
          f"(`benchmarks/peer_cycles.py --stage {no_peer[0]}`)"] if no_peer else [])
    gap = f"Not measured yet: {'; '.join(gaps)}.\n" if gaps else ""
    return ("\n" + quality + "The 120-frame shot figures add 96 frames at the 24-frame run's median to that run's "
            "whole process (and bake).\n" + gap + "".join(out))


B_START, B_END = "<!-- budget:start -->", "<!-- budget:end -->"


def impostor_budget() -> str:
    """The impostor's error by source (benchmarks/impostor_budget.py), for the README and docs/method.md."""
    r = json.loads((ROOT / "benchmarks" / "results" / "impostor_budget.json").read_text())
    rows = {x["name"]: x for x in r["rows"]}
    base = rows.get("blend defaults")
    light = next((x for x in r["rows"] if x["family"] == "volume"), None)
    frames = ", ".join(f"{f:g}" for f in r["frames"])
    lines = []
    for x in r["rows"]:
        vs = x.get("mean_flip_vs_bake_light")
        change = (f"{x['mean_flip'] - base['mean_flip']:+.4f}" if base is not None and x is not base
                  and x["family"] != "volume" else "")
        cmd = " ".join([*(f"-s {k}={v}" for k, v in x["settings"].items()),
                        *(f"forest {k} {v:g}" for k, v in x["forest"].items() if k != "lodTarget" or v != 1.0),
                        *x["bake_args"]])
        bake = f"{x['bake_seconds']:.0f} s, {x['bake_bytes'] / 1e6:.0f} MB" if "bake_bytes" in x else "-"
        lines.append(f"| {x['name']} | {x['source']} | {f'`{cmd}`' if cmd else 'nothing'} | {x['mean_flip']:.4f} | {change} | "
                     f"{'' if vs is None else f'{vs:.4f}'} | {bake} | "
                     + ", ".join(f"{e['flip']:.3f}" for e in x["frames"]) + " |")
    summary = ""
    if base is not None and light is not None:
        summary = (f"\nThe bake's own light, volume-rendered, is {light['mean_flip']:.4f} from the reference: the floor of "
                   f"every impostor lit by this bake. The impostor at its defaults is {base['mean_flip']:.4f} from the "
                   f"reference and {base['mean_flip_vs_bake_light']:.4f} from that bake-light render: the part that "
                   "views, texels, blending and the card shadows make. A row's change is what its one change buys.")
        same = [x["name"] for x in r["rows"] if x is not base and x["family"] != "volume"
                and x.get("bake_bytes") == base.get("bake_bytes")
                and max(abs(e["flip"] - b["flip"]) for e, b in zip(x["frames"], base["frames"])) < 1e-4]
        if same:
            summary += (f" {', '.join(same)}: the same bake size and no frame's FLIP changed by 0.0001 (a tile is "
                        "capped at two texels a voxel across the tree's bounding sphere, `demand.resolution`'s "
                        "min_texel, which the defaults already reach here).")
        best = min((x for x in r["rows"] if x["family"] != "volume"), key=lambda x: x["mean_flip"])
        summary += (f" The lowest impostor row is {best['name']}: FLIP {best['mean_flip']:.4f}, "
                    f"{best['mean_flip_vs_bake_light']:.4f} from the bake's light.\n")
    return f"""
`.venv/bin/python benchmarks/impostor_budget.py` ({r['stage']}, {r['resolution']}, frames {frames}; measured
{r['measured']} at {r['commit']}): each row changes one thing of the blend impostor and renders the frames through
`sylva render` over a bake of its own, against the frontier's cached converged reference.

| row | source | what changes | FLIP | change from the defaults | FLIP against the bake's light | bake | per frame |
|---|---|---|---|---|---|---|---|
{chr(10).join(lines)}
{summary}"""


BL_START, BL_END = "<!-- bakelight:start -->", "<!-- bakelight:end -->"


def bake_light() -> str:
    r = json.loads((ROOT / "benchmarks" / "results" / "bake_light.json").read_text())
    frames = ", ".join(f"{f:g}" for f in r["frames"])
    lines = [f"`.venv/bin/python benchmarks/bake_light.py` ({r['stage']}, its whole shot {r['bake_frames']} at "
             f"{r['resolution'][0]}x{r['resolution'][1]}; measured {r['date']} at {r['commit']}, {r['repeats']} "
             f"round(s), the settings interleaved in one process): each setting bakes the forest, then renders the "
             f"blend impostor's frames {frames} from that bake against the frontier's converged reference.", "",
             "| the bake's views lit with | settings | bake s | speed against the hybrid bake | FLIP mean / max |",
             "|---|---|---|---|---|"]
    for name, row in r["settings"].items():
        shipped = " (the default)" if name == r["default"] else ""
        settings = " ".join(f"{k}={v}" for k, v in row["settings"].items())
        lines.append(f"| {name}{shipped} | `{settings}` | {row['bake_seconds_median']:.1f} | "
                     f"{row['bake_speedup_vs_hybrid']:.2f}x | {row['flip_mean']:.4f} / {row['flip_max']:.4f} |")
    return "\n" + "\n".join(lines) + "\n"


BM_START, BM_END = "<!-- bakemarch:start -->", "<!-- bakemarch:end -->"


def bake_march() -> str:
    r = json.loads((ROOT / "benchmarks" / "results" / "bake_march.json").read_text())
    diff = ", ".join(f"{k} {v:.3g}" for k, v in r["max_abs_difference"].items())
    one, two = (sum(r["seconds"][k]) / len(r["seconds"][k]) for k in ("one march", "two marches"))
    return (f"\n`.venv/bin/python benchmarks/bake_march.py` ({r['stage']} with the frontier's 7.5-degree grid, the "
            f"demand of frames {r['bake_frames']}; every {r['every']}th view of each tree, {r['views']} views; "
            f"{r['repeats']} rounds, the two ways in turn view by view, one process; measured {r['date']} at "
            f"{r['commit']}): the views' colour and dome share in one march {one:.1f} s a round, in two marches "
            f"(colour, then the dome alone) {two:.1f} s: **{r['speedup_median']:.2f}x** "
            f"(rounds {', '.join(f'{x:.2f}x' for x in r['speedup_per_round'])}); the largest difference between "
            f"the two ways' pixels: {diff}." + _whole_bake(r) + "\n")


AB_START, AB_END = "<!-- abframes:start -->", "<!-- abframes:end -->"


def ab_frames() -> str:
    r = json.loads((ROOT / "benchmarks" / "results" / "ab_frames.json").read_text())
    first, last = r["frames"]
    rows = ["", f"`.venv/bin/python benchmarks/ab_frames.py --a <checkout at {r['a']['commit']}>` (B: "
                f"{r['b']['commit']}; sample_stages/forest.usda frames {first}-{last} at "
                f"{r['resolution'][0]}x{r['resolution'][1]}, {r['repeats']} interleaved rounds, the order alternating; "
                f"measured {r['date']}): the median seconds a frame of each side and the median of the rounds' "
                f"B / A ratios, for the frame and for the render kernel alone (the EXR header's render_seconds).", "",
            "| method | A s a frame | B s a frame | B / A a frame (rounds) | B / A the kernel (rounds) | largest pixel "
            "difference |", "|---|---|---|---|---|---|"]
    for m, x in r["methods"].items():
        rounds = ", ".join(f"{v:.2f}" for v in x["ratios_b_over_a"])
        kernel = ", ".join(f"{v:.2f}" for v in x.get("kernel_ratios_b_over_a", []))
        rows.append(f"| {m} | {x['median_a']:.3f} | {x['median_b']:.3f} | **{x['median_ratio']:.3f}** ({rounds}) | "
                    f"**{x.get('median_kernel_ratio', float('nan')):.3f}** ({kernel}) | {x['max_pixel_difference']:g} |")
    return "\n".join(rows) + "\n"


def _whole_bake(r: dict) -> str:
    """The whole 7.5-degree bake (bake_march.py --whole) and what the second march would add to it."""
    if not r.get("whole_bake_seconds"):
        return ""
    return (f" The whole bake of the forest on that grid, `sylva bake` as the frontier runs it, in the same run: "
            f"{r['whole_bake_seconds']:.0f} s; a second march over its {r['views_all']} views would add about "
            f"{r['second_march_seconds_over_all_views']:.0f} s (the sampled views' difference, scaled).")


def _stage_table(r: dict) -> list:
    """A lights benchmark's table: each stage's bake, frame seconds and mean FLIP."""
    lines = ["| stage | bake s | " + " | ".join(f"frame {f:g} s" for f in r["frames"]) + " | FLIP mean |",
             "|---|---|" + "---|" * len(r["frames"]) + "---|"]
    for name, row in r["rows"].items():
        lines.append(f"| {name} | {row['bake_seconds']:.1f} | "
                     + " | ".join(f"{row['frame_seconds'][f'{f:g}']:.3f}" for f in r["frames"])
                     + f" | {row['flip_mean']:.4f} |")
    return lines


LL_START, LL_END = "<!-- local_lights:start -->", "<!-- local_lights:end -->"


def local_lights() -> str:
    r = json.loads((ROOT / "benchmarks" / "results" / "local_lights.json").read_text())
    frames = ", ".join(f"{f:g}" for f in r["frames"])
    lanterns = r["lanterns"]
    lines = [f"`.venv/bin/python benchmarks/local_lights.py` ({r['stage']} and the same forest with "
             f"{len(lanterns)} SphereLight lanterns (radius {lanterns[0]['radius']:g}, intensity "
             f"{lanterns[0]['intensity']:g}, {lanterns[0]['height']:g} above the ground between a frame's camera and "
             f"its nearest tree); frames {frames} at {r['resolution'][0]}x{r['resolution'][1]}, {r['repeats']} "
             f"interleaved rounds after a warm-up, one process; measured {r['date']} at {r['commit']}): the bake of "
             f"the whole shot and the {r['method']} frames, FLIP against the volume reference of the stage with the "
             "lanterns (each lantern a shadow ray from every sample).", "",
             *_stage_table(r)]
    ratio = r["lanterns_over_none"]
    share = r["reference_flip_without_lanterns"]
    lines += ["", "The lanterns' own share of the reference (its FLIP without them): "
              + ", ".join(f"frame {f} {v:.4f}" for f, v in share.items()) + ". The approximation costs "
              + ", ".join(f"{v:.2f}x frame {f}" for f, v in ratio["frame"].items())
              + f" and {ratio['bake']:.2f}x the bake (the same bake: the lanterns are not baked); the frame without "
              f"the lanterns (what the impostors drew before) has {1 / ratio['flip']:.2f}x its FLIP."]
    last = f"{r['frames'][-1]:g}"
    if (ROOT / "benchmarks" / "results" / f"local_lights_f{last}.png").exists():
        lines += ["", f"![frame {last}: the reference, the impostors' approximation, the lanterns left out]"
                      f"(benchmarks/results/local_lights_f{last}.png)"]
    return "\n" + "\n".join(lines) + "\n"


LI_START, LI_END = "<!-- lights:start -->", "<!-- lights:end -->"


def lights() -> str:
    r = json.loads((ROOT / "benchmarks" / "results" / "lights.json").read_text())
    fill = r["fill"]
    frames = ", ".join(f"{f:g}" for f in r["frames"])
    lines = [f"`.venv/bin/python benchmarks/lights.py` ({r['stage']} and the same forest with a fill DistantLight "
             f"of {100 * fill['share']:.0f}% of the key's intensity, {fill['azimuth_turn']:g} degrees round from it "
             f"and {fill['elevation']:g} up; frames {frames} at {r['resolution'][0]}x{r['resolution'][1]}, "
             f"{r['repeats']} interleaved rounds after a warm-up, one process; measured {r['date']} at "
             f"{r['commit']}): the bake of the whole shot and the {r['method']} frames, FLIP against the volume "
             "reference of the stage with the fill.", "",
             *_stage_table(r)]
    ratio = r["fill_over_key"]
    lines += ["", f"The fill costs {ratio['bake']:.2f}x the bake and "
              + ", ".join(f"{v:.2f}x frame {f}" for f, v in ratio["frame"].items())
              + f"; without its light pass (the frame the impostors drew before) the FLIP is "
              f"{1 / ratio['flip']:.2f}x as large."]
    return "\n" + "\n".join(lines) + "\n"


def _replace(text: str, start: str, end: str, body: str) -> str:
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + body + end + tail


def _settings(summary: dict) -> str:
    """A variant's impostor settings as `-s` options, e.g. ` (-s warp=gather)`."""
    s = summary.get("settings") or {}
    return " (" + " ".join(f"-s {k}={v}" for k, v in s.items()) + ")" if s else ""


def figures() -> str:
    load = lambda name: json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())  # noqa: E731
    f, b, e, r = load("forest"), load("bake"), load("emit"), load("reference")
    runs = f["runs"]
    spread = ", ".join(f"{x:g}" for x in runs["spread"])
    shot = f"{runs['shot'][0]:g}-{runs['shot'][-1]:g}"
    keys = [k for k in f["summary"]["spread"] if k != "volume"]
    rows = []
    for k in keys:
        a, c = f["summary"]["spread"][k], f["summary"]["shot"][k]
        ph = c["mean_phase_seconds"]
        name, lod = k.rsplit("-", 1)
        made = (f"; view textures made {c['mean_view_textures_made']:.0f} of {c['mean_view_textures']:.0f} a frame"
                if "mean_view_textures" in c else "")
        label = (f"auto, budget {name.split('-', 1)[1]} (LOD target {lod}; volume trees a frame "
                 f"{a.get('mean_volume_trees', 0):.1f} / {c.get('mean_volume_trees', 0):.1f})"
                 if name.startswith("auto-") else f"impostor `{name}`{_settings(c)} (LOD target {lod})")
        rows.append(f"| {label} | {a['speedup']:.1f}x / "
                    f"{c['speedup']:.1f}x | {a['mean_flip']:.3f} / {c['mean_flip']:.3f} (max {a['max_flip']:.3f}) | "
                    f"{c['popping']:+.4f} | {a['mean_seconds']:.2f} / {c['mean_seconds']:.2f} s (scene "
                    f"{ph['scene_seconds'] * 1000:.0f} ms, synthesis {ph['synthesis_seconds'] * 1000:.0f} ms, render "
                    f"{(ph['render_seconds'] + ph['prepare_seconds']) * 1000:.0f} ms{made}) | {c['once_seconds']:.1f} s | "
                    f"{c['peak_rss_mb']:.0f} MB |")
    va, vc = f["summary"]["spread"]["volume"], f["summary"]["shot"]["volume"]
    per_frame = {k: ", ".join(f"{x['flip']:.3f}" for x in f["measured"]["spread"][k]["rows"]) for k in keys}
    flips = "; ".join(f"`{k}` {v}" for k, v in per_frame.items())
    bakes = "; ".join(f"{layout} layout {bk['bake_seconds']:.1f} s, {bk['tiles']} tiles, {bk['texels'] / 1e6:.1f} M "
                      f"texels, {bk['bake_bytes'] / 1e6:.1f} MB"
                      for layout, bk in f.get("bakes", {"azel": {"tiles": 0, "texels": 0, **f["bake"]}}).items())
    return f"""
| `benchmarks/forest.py`: sample forest, 1280x720; spread frames {spread} / shot {shot} | speedup over the reference (spread / shot; target 30x) | mean FLIP against the reference (spread / shot) | popping (shot) | seconds a frame (spread / shot; phases on the shot) | once per shot (bakes, packing, shadow maps, first frame) | peak RSS |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}
| reference (`--method volume`) | 1x | 0 | 0 | {va['mean_seconds']:.2f} / {vc['mean_seconds']:.2f} s | light {vc['once_seconds']:.1f} s | {vc['peak_rss_mb']:.0f} MB |

FLIP per spread frame: {flips}. The bake, once for the shot: {bakes}. Popping is the mean absolute change from the frame
before, impostor minus reference, over the shot (0: it changes exactly as the reference does).

| `benchmarks/bake.py`: the 8 trees, 30 x 30 degree grid | value |
|---|---|
| demand of frames 1-120 | {b["demand_total"]["tiles"]} tiles in {b["demand_total"]["seconds"]:.1f} s, {b["demand_total"]["atlas_bytes"] / 1e6:.1f} MB of atlases |
| full sphere, same tile size | {b["sphere_total"]["tiles"]} tiles in {b["sphere_total"]["seconds"]:.1f} s, {b["sphere_total"]["atlas_bytes"] / 1e6:.1f} MB |
| per tile (224x224, EXR of half-float colour and float depth, shadow tiles included) | {b["demand_total"]["seconds"] / b["demand_total"]["tiles"] * 1000:.0f} ms |
| paper Table 2 (computed, 1 byte a channel, 64^3, four directions in memory) | pre-pass 380 / 335 / 324 KB at Ds / 2Ds / 4Ds; volume 2048 KB |

| `benchmarks/emit.py`: frames 1-120, every 7th | value |
|---|---|
| emit per frame (mean) | {e["mean_seconds"]:.2f} s |
| view textures per frame | {e["mean_atlas_bytes"] / 1e6:.2f} MB (half-float EXR) |
| share rate (1 - textures / billboards) | {e["mean_share_rate"]:.2f} |
| seconds per million texels synthesised | {e["mean_seconds_per_megatexel"]:.2f} |
| consecutive frames 41-47: reusing earlier frames' textures / not | {e["consecutive"]["seconds_reuse"]:.2f} s / {e["consecutive"]["seconds_no_reuse"]:.2f} s a frame ({e["consecutive"]["reuse_rate"]:.0%} of textures reused) |

| `benchmarks/reference.py` | value |
|---|---|
{_ceiling_row(r)}| trilinear density samples per second (camera + light, 2 threads) | {r["samples_per_second"] / 1e6:.1f} M (target 180 M): camera rays {r["camera_samples_per_second"] / 1e6:.1f} M, shadow rays {r["light_samples_per_second"] / 1e6:.1f} M |
| the machine's random 4-byte fetches per second, same run | {r["random_fetch_per_second"] / 1e6:.1f} M (ratio {r["memory_floor_ratio"]:.2f}) |
| 64^3 tree, 512x512, light included | {r["tree_frame_seconds"]:.2f} s |
| sample forest frame 1, 1280x720 (light {r["forest_light_seconds"]:.1f} s + camera rays {r["forest_render_seconds"]:.1f} s) | {r["forest_frame_seconds"]:.2f} s |
{_grid_row(r)}
| peak RSS | {r["peak_rss_mb"]:.0f} MB |
"""


def _ceiling_row(r) -> str:
    """The headline: the camera pass against a plain trilinear march on the same rays and grids, when measured."""
    if "plain_march_samples_per_second" not in r:
        return ""
    return (f"| **camera pass, sample forest frame 1: samples per second against a plain one-channel trilinear "
            f"march over the same rays and grids (the ceiling), same run** | **{r['camera_samples_per_second'] / 1e6:.1f}"
            f" M against {r['plain_march_samples_per_second'] / 1e6:.1f} M: {r['camera_over_ceiling']:.2f} of the "
            f"ceiling** (target {r['camera_target_over_ceiling']:.1f}); the light pass apart: "
            f"{r['light_samples_per_second'] / 1e6:.1f} M samples/s |\n")


def _grid_row(r) -> str:
    """The fast preview's row (`sky_shadows` grid on the same frame and light), when measured."""
    if "forest_grid_render_seconds" not in r:
        return ""
    return (f"| the same frame with `-s sky_shadows=grid` (the dome read from the per-voxel grid) | camera rays "
            f"{r['forest_grid_render_seconds']:.1f} s; its image {100 * r['forest_grid_mean_abs_difference']:.2f}% "
            f"from the default's (mean absolute difference) |")


def main() -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if START not in text or END not in text:
        print(f"README.md has no {START} ... {END} markers", file=sys.stderr)
        return 1
    text = _replace(text, START, END, figures())
    if A_START in text and (ROOT / "benchmarks" / "results" / "accuracy.json").exists():
        text = _replace(text, A_START, A_END, accuracy())
    if F_START in text and (ROOT / "benchmarks" / "results" / "farm.json").exists():
        text = _replace(text, F_START, F_END, farm())
    if M_START in text and (ROOT / "benchmarks" / "results" / "error_model.json").exists():
        text = _replace(text, M_START, M_END, error_model())
    if P_START in text and (ROOT / "benchmarks" / "results" / "paper_tables.json").exists():
        text = _replace(text, P_START, P_END, paper_tables())
    if S_START in text and (ROOT / "benchmarks" / "results" / "scale.json").exists():
        text = _replace(text, S_START, S_END, scale())
    if C_START in text and (ROOT / "benchmarks" / "results" / "compile.json").exists():
        text = _replace(text, C_START, C_END, compile_times())
    if _frontier() is not None:
        if FR_START in text:
            text = _replace(text, FR_START, FR_END, frontier())
        if FH_START in text:
            text = _replace(text, FH_START, FH_END, frontier_headline())
    if (ROOT / "benchmarks" / "results" / "impostor_budget.json").exists():
        budget = impostor_budget()
        if B_START in text:
            text = _replace(text, B_START, B_END, budget)
        method = ROOT / "docs" / "method.md"
        doc = method.read_text()
        if B_START in doc:
            method.write_text(_replace(doc, B_START, B_END, budget))
    if BL_START in text and (ROOT / "benchmarks" / "results" / "bake_light.json").exists():
        text = _replace(text, BL_START, BL_END, bake_light())
    if AB_START in text and (ROOT / "benchmarks" / "results" / "ab_frames.json").exists():
        text = _replace(text, AB_START, AB_END, ab_frames())
    if BM_START in text and (ROOT / "benchmarks" / "results" / "bake_march.json").exists():
        text = _replace(text, BM_START, BM_END, bake_march())
    if LI_START in text and (ROOT / "benchmarks" / "results" / "lights.json").exists():
        text = _replace(text, LI_START, LI_END, lights())
    if LL_START in text and (ROOT / "benchmarks" / "results" / "local_lights.json").exists():
        text = _replace(text, LL_START, LL_END, local_lights())
    readme.write_text(text)
    print("README.md: benchmark figures updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
