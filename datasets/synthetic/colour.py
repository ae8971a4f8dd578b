"""Light colours from colour temperature: Planck's law through the CIE 1931 2-degree observer.

The colour matching functions are the multi-lobe Gaussian fit of Wyman, Sloan and Shirley
("Simple Analytic Approximations to the CIE XYZ Color Matching Functions", JCGT 2013), accurate
to about 1 % of the tabulated functions, which is far below what a light's colour needs here.
"""
from __future__ import annotations

import numpy as np

#: XYZ -> linear sRGB / Rec. 709 primaries, D65 white.
_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986],
                         [-0.9689, 1.8758, 0.0415],
                         [0.0557, -0.2040, 1.0570]])
_LAMBDA_NM = np.arange(380.0, 781.0, 1.0)


def _lobe(lam, mu, s1, s2):
    s = np.where(lam < mu, s1, s2)
    return np.exp(-0.5 * ((lam - mu) / s) ** 2)


def _cmf(lam: np.ndarray) -> np.ndarray:
    """(N, 3) CIE 1931 x-bar, y-bar, z-bar at wavelengths `lam` (N,) in nm."""
    x = 1.056 * _lobe(lam, 599.8, 37.9, 31.0) + 0.362 * _lobe(lam, 442.0, 16.0, 26.7) \
        - 0.065 * _lobe(lam, 501.1, 20.4, 26.2)
    y = 0.821 * _lobe(lam, 568.8, 46.9, 40.5) + 0.286 * _lobe(lam, 530.9, 16.3, 31.1)
    z = 1.217 * _lobe(lam, 437.0, 11.8, 36.0) + 0.681 * _lobe(lam, 459.0, 26.0, 13.8)
    return np.stack([x, y, z], axis=-1)


_CMF = _cmf(_LAMBDA_NM)


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB colour of a black body at `kelvin` (1000..40000 K), scaled so that the mean
    of the three channels is 1 (so a light of strength s shows s as its mean channel value).

    Returns (3,) float64, every channel >= 0 (out-of-gamut negatives clipped before scaling).
    """
    if not 1000.0 <= kelvin <= 40000.0:
        raise ValueError(f"colour temperature must be in 1000..40000 K, got {kelvin}")
    lam_m = _LAMBDA_NM * 1e-9
    spd = lam_m ** -5 / np.expm1(1.4388e-2 / (lam_m * kelvin))
    rgb = np.clip(_XYZ_TO_SRGB @ (spd @ _CMF), 0.0, None)
    return rgb / rgb.mean()
