"""The reference against Mitsuba 3, the outside renderer, on a volume unlike
the sample's (benchmarks/accuracy.py's Henyey-Greenstein cloud), small enough
for CI: the same model rendered by both, term by term."""
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import accuracy  # noqa: E402

pytest.importorskip("mitsuba")


@pytest.mark.slow
def test_reference_agrees_with_mitsuba_term_by_term():
    name, vol, res, spp = "hg", accuracy.volumes()["hg"], 32, 384
    renders = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key in ("sun", "dome", "ground"):
            stage = accuracy.sylva_stage(Path(tmp), name, vol, key, res)
            aovs, _ = accuracy.render_sylva(stage, {"subsamples": 4})
            a, _ = accuracy.render_mitsuba(name, vol, key, res, spp, 1, "scalar_rgb")
            b, _ = accuracy.render_mitsuba(name, vol, key, res, spp, 2, "scalar_rgb")
            renders[key] = (aovs["color"].astype(np.float64), a, b, aovs["alpha"])
    tree = renders["sun"][3] > 0.05
    ground = renders["sun"][3] < 1e-4
    sun = accuracy.compare(*renders["sun"][:3], tree)
    dome = accuracy.compare(*renders["dome"][:3], tree)
    gsun = accuracy.compare(*renders["ground"][:3], ground)
    gdome = accuracy.compare(*renders["dome"][:3], ground)
    print(sun, dome, gsun, gdome)
    # means agree to a fraction of a percent (Mitsuba's noise on the mean is ~0.1%)
    assert abs(sun["mean_ratio"] - 1) < 0.01
    assert abs(dome["mean_ratio"] - 1) < 0.02
    assert abs(gsun["mean_ratio"] - 1) < 0.005
    assert abs(gdome["mean_ratio"] - 1) < 0.01
    # one sun for volumes and surfaces
    assert abs(gsun["mean_ratio"] / sun["mean_ratio"] - 1) < 0.01
    # per pixel beyond Mitsuba's own noise
    assert sun["rel_rmse"] < 0.03 and gsun["rel_rmse"] < 0.01
    assert dome["rel_rmse"] < 0.05 and gdome["rel_rmse"] < 0.02
