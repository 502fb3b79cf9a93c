"""Image metrics: identity, a known difference, the contrast ratio."""
import numpy as np
import pytest

from sylva.tools import metrics


def test_identical_images():
    rng = np.random.default_rng(1)
    a = rng.random((32, 32, 3)).astype(np.float32)
    m = metrics.compare(a, a)
    assert m["mean_abs"] == 0 and m["flip"] == 0 and m["ssim"] == pytest.approx(1.0)
    assert m["psnr"] == float("inf") and m["contrast_ratio"] == pytest.approx(1.0)


def test_known_difference_and_flatter_image():
    ref = np.zeros((32, 32, 3), np.float32)
    ref[:, 16:] = 0.8
    test = ref + 0.1
    assert metrics.psnr(test, ref) == pytest.approx(20.0, abs=1e-3)     # mse 0.01
    flat = 0.5 * ref + 0.2                                               # same mean-ish, less contrast
    assert metrics.compare(flat, ref)["contrast_ratio"] < 1.0
    assert 0 < metrics.flip(flat, ref) < 1
