"""The insertion composite of METHOD.md section 7 (thesis A.1), in numpy.

Inputs are the three separately rendered layers of one view: the object O (premultiplied
linear RGB with its coverage alpha, the environment map invisible to the camera), the shadow S
(the shadow catcher's ratio, the plane lit with the object over the plane lit without it: the
shadow "on white", 1 where nothing is occluded) and the background B. The shadow is darkened
as S' = S^2 and

    out = O + (1 - alpha) * S' * B,

which is out = S' * B outside the object (alpha = 0) and O inside it (alpha = 1), the thesis's
rule; edge pixels the object covers partly blend the two by coverage.
"""
from __future__ import annotations

import numpy as np


def darken_shadow(shadow: np.ndarray) -> np.ndarray:
    """S' = S^2 of a shadow ratio (H, W) or (H, W, 3), clipped to [0, 1] first (a ratio above 1
    is Monte-Carlo noise of an unshadowed pixel). float32."""
    s = np.clip(np.asarray(shadow, dtype=np.float32), 0.0, 1.0)
    return s * s


def composite(obj_rgb: np.ndarray, alpha: np.ndarray, shadow: np.ndarray, background: np.ndarray) -> np.ndarray:
    """O + (1 - alpha) * S^2 * B.

    obj_rgb: (H, W, 3) premultiplied linear RGB of the object (0 off it); alpha: (H, W) coverage
    in [0, 1]; shadow: (H, W, 3) or (H, W) ratio; background: (H, W, 3) linear, same units as
    obj_rgb. Returns (H, W, 3) float32.
    """
    o = np.asarray(obj_rgb, dtype=np.float32)
    a = np.clip(np.asarray(alpha, dtype=np.float32), 0.0, 1.0)
    b = np.asarray(background, dtype=np.float32)
    s = darken_shadow(shadow)
    if s.ndim == 2:
        s = s[..., None]
    if o.ndim != 3 or o.shape[2] != 3 or a.shape != o.shape[:2] or b.shape != o.shape or s.shape[:2] != a.shape:
        raise ValueError(f"composite: shapes differ: object {o.shape}, alpha {a.shape}, shadow {np.shape(shadow)}, "
                         f"background {b.shape}")
    return (o + (1.0 - a)[..., None] * s * b).astype(np.float32)
