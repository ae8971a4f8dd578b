"""A small RESULTS folder in contract 9's layout, for the study's tests and bench (no renders).

`make_results(root, methods, queries)` writes RESULTS/renders.parquet (query_id, home,
difficulty, object, method, png, exr, mask) and RESULTS/results.json, with one small PNG per
(query, object, method), written by OpenCV: a shaded disc on a floor whose brightness and tint
depend on the method (the truth is the method "physical"), so images differ and are readable.
Queries alternate easy / hard. The exr and mask columns name files that are not written: the
study uses only the PNGs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cuboidmaps.schema import write_json


def make_results(root: str | Path, methods=("cuboid", "ni-pp", "lighthouse"), *, queries: int = 4,
                 objects=("diffuse-sphere",), size: int = 32, truth: str = "physical") -> Path:
    """Write a RESULTS folder under `root` and return it. Images are (size, size, 3) uint8."""
    import cv2
    import pandas as pd

    root = Path(root)
    (root / "renders").mkdir(parents=True, exist_ok=True)
    yy, xx = np.mgrid[0:size, 0:size]
    disc = ((yy - size / 2) ** 2 + (xx - size / 2) ** 2) < (size / 3) ** 2
    rows = []
    for q in range(queries):
        qid = f"h{q // 2:04d}-q{q:02d}"
        for obj in objects:
            for k, method in enumerate([truth, *methods]):
                img = np.empty((size, size, 3), np.uint8)
                img[:] = (90 + 10 * q % 60, 100, 110)
                shade = np.clip(80 + 140 * (xx / size) * (1 - 0.15 * k), 0, 255).astype(np.uint8)
                img[disc] = np.stack([shade, np.roll(shade, k, axis=1), shade // (1 + k % 2)], -1)[disc]
                rel = f"renders/{qid}_{obj}_{method}.png"
                cv2.imwrite(str(root / rel), img)
                rows.append({"query_id": qid, "home": f"h{q // 2:04d}", "difficulty": "easy" if q % 2 == 0 else "hard",
                             "object": obj, "method": method, "png": rel,
                             "exr": rel.replace(".png", ".exr"), "mask": rel.replace(".png", "_mask.png")})
    pd.DataFrame(rows).to_parquet(root / "renders.parquet", index=False)
    write_json(root / "results.json", {"methods": list(methods), "objects": list(objects), "metrics": [],
                                       "dataset": {"name": "study-test", "digest": "0"}, "code_version": "test"})
    return root
