"""`cuboidmaps convert structured3d|zind|matterport3d SRC --out DATASET [--json]`.

Converts a public dataset's homes into the raw format; `cuboidmaps validate DATASET` then
passes. What could not be converted (a missing or unexpected file, a door on one room only) is
listed, file and reason, and everything else is converted. Rerunning resumes: finished homes are
kept. Exit 0 when everything converted, 1 when something was skipped (the rest is written),
2 for usage errors (nothing written).
"""
from __future__ import annotations

import importlib
import json
import sys

from cuboidmaps.errors import UsageError

#: source name -> module with `convert(src, out, **options, progress) -> report dict`
CONVERTERS = {
    "structured3d": "cuboidmaps.datasets.converters.structured3d",
    "zind": "cuboidmaps.datasets.converters.zind",
    "matterport3d": "cuboidmaps.datasets.converters.matterport3d",
}


def register(sub) -> None:
    p = sub.add_parser("convert", help="convert Structured3D / ZInD / Matterport3D into the raw format",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("source", choices=tuple(CONVERTERS), help="which dataset SRC holds")
    p.add_argument("src", metavar="SRC", help="the source folder (one home / scene, or a folder of them)")
    p.add_argument("--out", required=True, help="the dataset folder to write (resumed if it holds this conversion)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--setting", default="full", help="structured3d: furniture setting full|simple|empty")
    p.add_argument("--light", default="raw", help="structured3d: lighting raw|cold|warm")
    p.add_argument("--layout", default="complete", help="zind: the room layout to use, complete|raw")
    p.add_argument("--assume-camera-height", type=float, default=None, metavar="METRES",
                   help="zind: convert floors whose scale_meters_per_coordinate is null at this assumed "
                        "camera height (default: such floors are skipped)")
    p.add_argument("--width", type=int, default=1024, help="matterport3d: equirect width in pixels (even)")
    p.add_argument("--hdr", action="store_true", help="matterport3d: colour from the raw HDR images (JPEG XR)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def options_for(args) -> dict:
    """The options of the chosen source from the parsed flags."""
    if args.source == "structured3d":
        return {"setting": args.setting, "light": args.light}
    if args.source == "matterport3d":
        return {"width": args.width, "hdr": args.hdr}
    if args.assume_camera_height is not None and not args.assume_camera_height > 0:
        raise UsageError(None, "--assume-camera-height", f"must be > 0 metres, got {args.assume_camera_height}")
    return {"layout": args.layout, "assume_camera_height": args.assume_camera_height}


def main(args) -> int:
    opts = options_for(args)
    module = importlib.import_module(CONVERTERS[args.source])
    report = module.convert(args.src, args.out, progress=not (args.no_progress or args.json), **opts)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        for p in report["skipped"]:
            print(f"skipped: {p['path']}: {p['field']}: {p['message']}".replace(": : ", ": "), file=sys.stderr)
        print(f"converted {len(report['homes'])} home(s) ({len(report['resumed'])} kept from an earlier run), "
              f"{report['panoramas']} panorama(s), {len(report['skipped'])} thing(s) skipped -> {args.out}",
              file=sys.stderr)
    if not report["homes"] and not report["resumed"]:
        return 1
    return 1 if report["skipped"] else 0
