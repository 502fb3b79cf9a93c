"""Image error against the reference: PSNR, SSIM (scikit-image), FLIP
(flip-evaluator), and the paper's "lower contrast" as a contrast ratio.

All take linear-radiance (H, W, 3) float arrays; SSIM and FLIP see the
clipped sRGB display image (what a viewer sees), PSNR the clipped linear one.
"""
from __future__ import annotations

import numpy as np

from sylva.io.imageio import to_display


def _display(rgb: np.ndarray) -> np.ndarray:
    return to_display(rgb).astype(np.float32) / 255.0


def psnr(test: np.ndarray, ref: np.ndarray) -> float:
    from skimage.metrics import peak_signal_noise_ratio

    with np.errstate(divide="ignore"):   # identical images: +inf
        return float(peak_signal_noise_ratio(np.clip(ref, 0, 1), np.clip(test, 0, 1), data_range=1.0))


def ssim(test: np.ndarray, ref: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    return float(structural_similarity(_display(ref), _display(test), channel_axis=2, data_range=1.0))


def flip(test: np.ndarray, ref: np.ndarray) -> float:
    """Mean LDR FLIP of the display images (0 identical, 1 worst)."""
    import flip_evaluator

    _, mean, _ = flip_evaluator.evaluate(_display(ref), _display(test), "LDR", inputsRGB=True,
                                         applyMagma=False, computeMeanError=True)
    return float(mean)


def contrast(rgb: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS contrast of luminance (standard deviation over mean) where mask is set."""
    lum = rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722
    values = lum[mask] if mask is not None else lum.ravel()
    mean = float(values.mean()) if values.size else 0.0
    return float(values.std() / mean) if mean > 0 else 0.0


def compare(test: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Every metric at once; contrast_ratio < 1 means the test is flatter than the reference."""
    c_ref = contrast(ref, mask)
    return {"mean_abs": float(np.abs(test - ref).mean()), "psnr": psnr(test, ref), "ssim": ssim(test, ref),
            "flip": flip(test, ref), "contrast_ratio": contrast(test, mask) / c_ref if c_ref > 0 else 1.0}
