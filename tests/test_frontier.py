"""benchmarks/frontier.py's arithmetic: the frontier, the volume's time at a
FLIP (log-interpolated) and the headline's speedups, against hand-worked
numbers; and the overlay a point renders, read back through USD."""
import importlib.util
import math
import sys
from pathlib import Path

import pytest
from pxr import Usd, UsdRender

from conftest import REPO

spec = importlib.util.spec_from_file_location("frontier", REPO / "benchmarks" / "frontier.py")
frontier = importlib.util.module_from_spec(spec)
sys.modules["frontier"] = frontier          # its dataclasses look their module up
spec.loader.exec_module(frontier)


def test_the_frontier_keeps_only_points_nothing_beats_on_both():
    pts = [(0.01, 100.0, "a"), (0.02, 10.0, "b"), (0.025, 20.0, "c"), (0.03, 5.0, "d"), (0.05, 6.0, "e")]
    assert [n for _, _, n in frontier.pareto(pts)] == ["a", "b", "d"]


def test_the_volume_time_at_a_flip_is_interpolated_in_log_time():
    front = [(0.01, 100.0, "a"), (0.03, 1.0, "b")]
    t, beyond = frontier.time_at(0.02, front)                   # halfway in FLIP: the geometric mean
    assert t == pytest.approx(10.0) and not beyond
    t, _ = frontier.time_at(0.015, front)
    assert t == pytest.approx(100.0 ** 0.75 * 1.0 ** 0.25)
    assert frontier.time_at(0.03, front) == (1.0, False)
    assert frontier.time_at(0.08, front) == (1.0, True)        # past the cheapest volume: flagged
    assert frontier.time_at(0.001, front) == (100.0, False)


def _point(family, flip, per_frame, shot):
    return {"family": family, "error": {"mean_flip": flip, "max_flip": flip}, "seconds_a_frame": per_frame,
            "shot_120_seconds": shot, "forest": {}, "args": [], "settings": {}}


def test_the_headline_is_the_best_other_point_against_the_volume_at_its_flip():
    result = {"shot_keys": ["shot_24_seconds", "shot_120_seconds"], "points": {
        "volume": _point("volume", 0.005, 200.0, 24000.0),
        "volume cheap": _point("volume", 0.045, 2.0, 300.0),
        "blend": _point("impostor", 0.025, 0.5, 150.0),        # volume at 0.025: sqrt(200 * 2) = 20 s a frame
        "auto": _point("auto", 0.045, 1.0, 200.0)}}            # volume at 0.045: 2 s
    head = frontier.headline(result)
    assert head["point"] == "blend"
    assert head["per_frame_speedup_vs_volume_frontier"] == pytest.approx(20.0 / 0.5)
    shot_volume = math.sqrt(24000.0 * 300.0)
    assert head["shot_speedup_vs_volume_frontier"] == pytest.approx(shot_volume / 150.0)
    assert head["speedup_vs_reference"] == pytest.approx(400.0)
    assert result["points"]["auto"]["per_frame_speedup_vs_volume_frontier"] == pytest.approx(2.0)
    assert result["volume_frontier"] == ["volume", "volume cheap"]


def test_a_point_renders_an_overlay_that_sets_resolution_and_the_bake_grid(tmp_path):
    stage = frontier.STAGES["forest"]
    path = frontier.overlay(tmp_path, stage, {"lodTarget": 0.5, "azimuthStep": 20.0})
    usd = Usd.Stage.Open(str(path))
    settings = UsdRender.Settings(usd.GetPrimAtPath(usd.GetMetadata("renderSettingsPrimPath")))
    assert tuple(settings.GetResolutionAttr().Get()) == (1280, 720)
    forest = usd.GetPrimAtPath("/World/Forest")
    assert forest.GetAttribute("sylva:forest:lodTarget").Get() == 0.5
    assert forest.GetAttribute("sylva:forest:azimuthStep").Get() == 20.0
    assert forest.GetAttribute("sylva:forest:elevationStep").Get() == 30.0       # untouched
    assert usd.GetEndTimeCode() == 120 and len(usd.GetPrimAtPath("/World/Forest").GetChildren()) >= 1


def test_the_reference_cache_key_follows_what_the_stage_composes_and_nothing_beside_it(tmp_path):
    import numpy as np

    from helpers_stages import stage_with_volumes
    from sylva.scene import fields

    field = fields.write_fields(tmp_path / "t.npz", {"density": np.ones((4, 4, 4), np.float32),
                                                     "color": np.ones((4, 4, 4, 3), np.float32)},
                                (0, 0, 0), (0.25,) * 3)
    usd = stage_with_volumes(tmp_path, [(field, (4, 4, 4), None)], eye=(5, -5, 2), target=(0.5, 0.5, 0.5))
    usd.GetRootLayer().Export(str(tmp_path / "s.usda"))
    stage = frontier.Stage("t", str(tmp_path / "s.usda"), (32, 18), (1,), (1, 2), 2, (1,), "test")
    before = frontier.stage_hash(stage)
    (tmp_path / "other_layout.usda").write_text("#usda 1.0\n")       # another stage's file beside it
    assert frontier.stage_hash(stage) == before
    fields.write_fields(field, {"density": np.full((4, 4, 4), 2.0, np.float32),
                                "color": np.ones((4, 4, 4, 3), np.float32)}, (0, 0, 0), (0.25,) * 3)
    assert frontier.stage_hash(stage) != before                      # the tree's field changed


def test_a_run_of_some_points_lists_the_others_from_their_own_run_and_counts_them_nowhere():
    same = {"resolution": "32x18", "error_frames": [1.0], "shot": [1.0, 2.0]}
    older = {**same, "commit": "aaa", "measured": "day 1", "points": {"x": {"v": 1}},
             "earlier_points": {"old": {"v": 0, "commit": "000", "measured": "day 0"}}}
    earlier = {**same, "commit": "bbb", "measured": "day 2", "points": {"a": {"v": 2}, "b": {"v": 3}},
               "earlier_points": older["earlier_points"]}
    r = {**same, "points": {"b": {"v": 4}, "volume": {"v": 5}}}
    frontier.keep_earlier(earlier, r)
    assert r["earlier_points"] == {"a": {"v": 2, "commit": "bbb", "measured": "day 2"},
                                   "old": {"v": 0, "commit": "000", "measured": "day 0"}}
    assert r["points"] == {"b": {"v": 4}, "volume": {"v": 5}}          # what the headline sees
    other = {**same, "resolution": "64x36", "points": {}}
    frontier.keep_earlier(earlier, other)                               # another resolution: nothing kept
    assert "earlier_points" not in other


def test_a_point_too_slow_for_a_shot_costs_a_frame_what_a_consecutive_frame_did():
    # frames 1, 80, 81 of a path: 80 comes after a jump (it lights every tree the jump brings into
    # view), 81 after 80: only 81's interval is what a frame of a consecutive shot costs
    rows = [{"frame": 1.0, "interval_seconds": 30.0}, {"frame": 80.0, "interval_seconds": 20.0},
            {"frame": 81.0, "interval_seconds": 2.0}]
    assert frontier.consecutive_interval(rows) == 2.0
    assert frontier.consecutive_interval(rows[:2]) is None
    p = {"error": {"rows": rows, "mean_interval_seconds": 11.0}, "bake_seconds": 5.0}
    frontier.figures(p, 24, 120)
    assert p["estimated"] and p["seconds_a_frame"] == 2.0
    # whether the shot runs: by that frame's cost (2 s), not the run's mean (11 s) that counts set-up and jump
    assert frontier.frame_estimate(p["error"]) == 2.0
    assert frontier.runs_shot(p["error"], 6.0) and not frontier.runs_shot(p["error"], 1.5)
    assert frontier.frame_estimate({"rows": rows[:2], "mean_interval_seconds": 25.0}) == 25.0
    assert p["shot_24_seconds"] == 5.0 + 30.0 + 23 * 2.0 and p["shot_120_seconds"] == p["shot_24_seconds"] + 96 * 2.0
    runs = {"error": {"rows": rows}, "bake_seconds": 0.0,
            "shot_runs": [{"median_frame_seconds": 0.5, "process_seconds": 20.0},
                          {"median_frame_seconds": 0.7, "process_seconds": 22.0}]}
    frontier.figures(runs, 24, 120)
    assert not runs["estimated"] and runs["seconds_a_frame"] == 0.6 and runs["shot_24_seconds"] == 21.0


def test_a_reference_cached_by_other_code_is_taken_only_when_a_frame_renders_bit_for_bit(tmp_path, monkeypatch):
    """After a code change the converged reference is not rendered again when
    the new code renders one of its frames bit for bit (the volume's pixels
    did not change); a cached reference whose pixels the code no longer makes
    is rendered again."""
    import numpy as np
    import OpenImageIO as oiio

    stage = frontier.Stage("tiny", "sample_stages/single_tree.usda", (24, 16), (1, 2), (1, 2), 2, (1,), "one tree")
    monkeypatch.setattr(frontier, "CACHE", tmp_path / "cache")
    monkeypatch.setattr(frontier, "code_hash", lambda: "code A")
    first = frontier.reference(tmp_path, stage, stage.error_frames, 0)
    assert "adopted" not in first
    monkeypatch.setattr(frontier, "code_hash", lambda: "code B")
    taken = frontier.reference(tmp_path, stage, stage.error_frames, 0)
    assert taken["adopted"]["code"] == "code A" and taken["key"][0] == "code B"
    for f in ("1", "2"):
        assert taken["files"][f] != first["files"][f] and frontier.same_pixels(Path(taken["files"][f]),
                                                                                Path(first["files"][f]))
    # code C: the cached pixels of the frame it checks are not what the code renders
    checked = Path(taken["files"][f"{taken['adopted']['frame']:g}"])
    buf = oiio.ImageBuf(str(checked))
    px = buf.get_pixels(oiio.FLOAT)
    px[..., 0] += 0.01
    out = oiio.ImageBuf(oiio.ImageSpec(buf.spec()))
    out.set_pixels(oiio.ROI(), np.ascontiguousarray(px))
    for ref in (first, taken):       # both cached copies altered
        out.write(str(Path(ref["files"][f"{taken['adopted']['frame']:g}"])))
    monkeypatch.setattr(frontier, "code_hash", lambda: "code C")
    again = frontier.reference(tmp_path, stage, stage.error_frames, 0)
    assert "adopted" not in again and again["key"][0] == "code C"


def test_the_headline_takes_a_point_the_volume_ladder_reaches_before_one_above_it():
    """A point above every volume setting's FLIP is set against the cheapest
    volume setting (more accurate than it): a larger ratio, not at equal
    FLIP. The headline is the best point within the ladder while there is one."""
    result = {"shot_keys": ["shot_24_seconds", "shot_120_seconds"], "points": {
        "volume": _point("volume", 0.005, 200.0, 24000.0),
        "volume cheap": _point("volume", 0.045, 2.0, 300.0),
        "blend": _point("impostor", 0.025, 0.5, 150.0),        # 20 s at its FLIP: 40x
        "blend coarse": _point("impostor", 0.08, 0.02, 100.0)}}   # beyond: against 2 s, 100x
    head = frontier.headline(result)
    assert head["point"] == "blend" and not head["beyond_volume_ladder"]
    assert result["points"]["blend coarse"]["per_frame_speedup_vs_volume_frontier"] == pytest.approx(100.0)
    del result["points"]["blend"]
    head = frontier.headline(result)
    assert head["point"] == "blend coarse" and head["beyond_volume_ladder"]
