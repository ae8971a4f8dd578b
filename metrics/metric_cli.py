"""`cuboidmaps metric NAME PRED GT [--mask MASK] [--json]` and `cuboidmaps metric --list`.

One registered image metric (metrics.images.METRICS) on two image files, so anyone can check a
number against another implementation: EXR, Radiance .hdr or PNG (read by
metrics.images.read_image). A StyleLight sphere metric takes its mask from the prediction's
alpha (an RGBA render of the protocol) unless --mask is given; object-mse needs --mask (or an
RGBA prediction); the others use the whole image. Prints `NAME: VALUE`, or with --json
`{"metric": NAME, "value": VALUE}` (value null, with a "reason", when the metric is undefined
for these images, e.g. a map without lights). Exit 0; 1 for a bad file; 2 for usage (an unknown
metric names the nearest ones).
"""
from __future__ import annotations

import json
import math

import numpy as np

from cuboidmaps.errors import UsageError

from . import images


def register(sub) -> None:
    p = sub.add_parser("metric", help="compute one registered image metric on two image files",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("name", nargs="?", metavar="NAME", help="a registered metric (see --list)")
    p.add_argument("pred", nargs="?", metavar="PRED", help="the prediction's image (EXR, .hdr or PNG)")
    p.add_argument("gt", nargs="?", metavar="GT", help="the ground truth's image")
    p.add_argument("--mask", metavar="MASK", help="mask image (> 0 = inside), e.g. the harness's object mask PNG")
    p.add_argument("--list", action="store_true", help="list the registered metrics")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=main)


def _listing(as_json: bool) -> str:
    rows = [{"metric": m.name, "kind": m.kind, "higher_is_better": m.higher_is_better, "version": m.version,
             "mask": m.mask, "aggregate": m.aggregate, "unit": m.unit, "description": m.description}
            for m in (images.METRICS[n] for n in images.names())]
    if as_json:
        return json.dumps(rows, indent=1)
    width = max(len(r["metric"]) for r in rows)
    return "\n".join(f"{r['metric']:<{width}}  {r['kind']:<6}  {'higher' if r['higher_is_better'] else 'lower '} "
                     f"is better  {r['description']}" for r in rows)


def evaluate(name: str, pred_path, gt_path, mask_path=None) -> dict:
    """{"metric", "value"} (+ "reason" when the value is undefined) for two image files."""
    metric = images.get_metric(name)
    pred_rgb, pred_alpha = images.read_image(pred_path)
    gt_rgb, _gt_alpha = images.read_image(gt_path)
    mask = images.read_mask(mask_path, pred_rgb.shape[:2]) if mask_path else None
    if mask is None and metric.mask == "required" and pred_alpha is not None:
        mask = pred_alpha > 0
    if mask is None and metric.mask == "required":
        raise UsageError(None, "--mask", f"{name} needs the object's mask: --mask MASK or an RGBA {pred_path}")
    # an RGBA prediction carries the StyleLight mask (alpha > 0) into compute's mask rule
    pred = pred_rgb if pred_alpha is None else np.concatenate([pred_rgb, pred_alpha[..., None]], axis=2)
    value = images.compute(name, pred, gt_rgb, mask)
    out = {"metric": name, "value": value if math.isfinite(value) else None}
    if not math.isfinite(value):
        out["reason"] = (images.dominant_light_error(pred_rgb.astype(float), gt_rgb.astype(float))[1]
                         if name == "dominant-light-angular" else "undefined for these images (empty mask?)")
    return out


def main(args) -> int:
    if args.list:
        print(_listing(args.json))
        return 0
    missing = [w for w, v in (("NAME", args.name), ("PRED", args.pred), ("GT", args.gt)) if v is None]
    if missing:
        raise UsageError(None, "arguments", f"missing {', '.join(missing)} (or use --list)")
    out = evaluate(args.name, args.pred, args.gt, args.mask)
    if args.json:
        print(json.dumps(out))
    else:
        shown = "undefined (" + out["reason"] + ")" if out["value"] is None else f"{out['value']:.9g}"
        print(f"{out['metric']}: {shown}")
    return 0
