"""`cuboidmaps validate DATASET`: check a raw dataset before hours are spent on it.

Decodes every file and reports every problem (file, field, message): rgb and depth agree in
size, values are finite and depth positive, poses are rigid, room polygons closed and simple,
passageways on a wall shared by the two rooms they join, ids unique, referenced files present.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from . import hdrio, schema
from .errors import CuboidmapsError, Problem, UsageError


def validate_panorama(pano_dir: Path) -> list[Problem]:
    """Problems of one panos/<id>/ folder (rgb.exr, depth.exr, pose.json)."""
    problems: list[Problem] = []
    rgb_p, depth_p, pose_p = pano_dir / schema.RGB_EXR, pano_dir / schema.DEPTH_EXR, pano_dir / schema.POSE_JSON
    rgb = depth = None
    try:
        rgb = hdrio.read_rgb(rgb_p)
        if (rgb < 0).any():
            neg = rgb < 0
            i, j = np.unravel_index(int(np.argmax(neg.any(axis=2))), neg.shape[:2])
            problems.append(Problem(str(rgb_p), "RGB", f"{int(neg.sum())} negative values, first at pixel "
                                                        f"(row {i}, col {j}); radiance must be >= 0"))
        if rgb.shape[1] != 2 * rgb.shape[0]:
            problems.append(Problem(str(rgb_p), "size", f"an equirect panorama is twice as wide as high, "
                                                         f"got {rgb.shape[1]}x{rgb.shape[0]}"))
    except CuboidmapsError as e:
        problems.extend(e.problems)
    try:
        depth = hdrio.read_depth(depth_p)
        bad = ~(depth > 0)  # NaN is already refused by read_depth; inf (no hit) is allowed
        if bad.any():
            i, j = np.unravel_index(int(np.argmax(bad)), bad.shape)
            problems.append(Problem(str(depth_p), "Z", f"{int(bad.sum())} depth values <= 0, first at pixel "
                                                        f"(row {i}, col {j}); depth must be > 0 metres"))
        if np.isinf(depth).all():
            problems.append(Problem(str(depth_p), "Z", "no pixel has a finite depth"))
    except CuboidmapsError as e:
        problems.extend(e.problems)
    if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape:
        problems.append(Problem(str(depth_p), "size", f"depth is {depth.shape[1]}x{depth.shape[0]} but "
                                                       f"rgb.exr is {rgb.shape[1]}x{rgb.shape[0]}"))
    v, probs = schema.read_json(pose_p)
    if not probs:
        _, probs = schema.parse_pose(v, str(pose_p))
    problems.extend(probs)
    return problems


def validate_home(home_dir: Path) -> list[Problem]:
    """Problems of one homes/<id>/ folder: home.json and every panorama it lists."""
    hp = home_dir / schema.HOME_JSON
    v, problems = schema.read_json(hp)
    home = None
    if not problems:
        home, problems = schema.parse_home(v, str(hp))
    panos_root = home_dir / schema.PANOS_DIR
    if home is None:
        # home.json is broken, but its panoramas can still be checked: every folder on disk
        if panos_root.is_dir():
            for pd in sorted(p for p in panos_root.iterdir() if p.is_dir() and not p.name.startswith(".")):
                problems.extend(validate_panorama(pd))
        return problems
    if home.id != home_dir.name:
        problems.append(Problem(str(hp), "home_id", f"must equal the folder name {home_dir.name!r}, got {home.id!r}"))
    listed = {p.id for p in home.panoramas}
    for ref in home.panoramas:
        pd = panos_root / ref.id
        if not pd.is_dir():
            problems.append(Problem(str(hp), f"panoramas[{ref.id}]", f"folder {pd} not found"))
            continue
        problems.extend(validate_panorama(pd))
    if panos_root.is_dir():
        for extra in sorted(p for p in panos_root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if extra.name not in listed:
                problems.append(Problem(str(extra), "", "panorama folder not listed in home.json's panoramas"))
    return problems


def validate_dataset(dataset_dir: str | os.PathLike, progress=None) -> list[Problem]:
    """Every problem of a dataset folder, in a stable order (dataset.json, then homes by name)."""
    root = Path(dataset_dir)
    dj = root / schema.DATASET_JSON
    v, problems = schema.read_json(dj)
    if not problems:
        _, problems = schema.parse_dataset_meta(v, str(dj))
    homes = schema.home_dirs(root)
    if not (root / schema.HOMES_DIR).is_dir():
        problems.append(Problem(str(root / schema.HOMES_DIR), "", "folder not found (a dataset keeps its homes there)"))
    elif not homes:
        problems.append(Problem(str(root / schema.HOMES_DIR), "", "holds no home folders"))
    for h in homes:
        problems.extend(validate_home(h))
        if progress is not None:
            progress(h.name)
    return problems


def register(sub) -> None:
    p = sub.add_parser("validate", help="check a raw dataset (decodes every file)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="dataset folder (holds dataset.json and homes/)")
    p.add_argument("--json", action="store_true", help='print {"ok": bool, "problems": [...]}')
    p.set_defaults(func=main)


def main(args) -> int:
    root = Path(args.dataset)
    if not root.is_dir():
        raise UsageError(root, "dataset", "dataset folder not found")
    problems = validate_dataset(root)
    if args.json:
        print(json.dumps({"ok": not problems, "problems": [p.to_json() for p in problems]}, indent=1))
    else:
        for p in problems:
            print(p)
        n_homes = len(schema.home_dirs(root))
        print(f"{'ok' if not problems else 'FAILED'}: {len(problems)} problem(s) in {n_homes} home(s)",
              file=sys.stderr)
    return 0 if not problems else 1


def demo_stage(ctx) -> dict:
    """Demo stage: validate the dataset the synth stage produced; fails the demo if not clean."""
    problems = validate_dataset(ctx.dataset)
    if problems:
        raise CuboidmapsError.from_problems(problems)
    return {"ok": True, "homes": len(schema.home_dirs(ctx.dataset))}
