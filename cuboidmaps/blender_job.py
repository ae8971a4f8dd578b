"""Child-process entry point for `cuboidmaps.blender.run_job`: python -m cuboidmaps.blender_job ARGS RESULT.

Imports the target, calls it with the JSON keyword arguments, writes the JSON result atomically.
Any exception exits non-zero with its traceback on stderr (the parent reports the tail).
"""
import importlib
import json
import os
import sys


def main(argv) -> int:
    args_path, result_path = argv[1], argv[2]
    with open(args_path, encoding="utf-8") as fh:
        spec = json.load(fh)
    mod, fn = spec["target"].split(":")
    result = getattr(importlib.import_module(mod), fn)(**spec["kwargs"])
    tmp = result_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(result if result is not None else {}, fh)
    os.replace(tmp, result_path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
