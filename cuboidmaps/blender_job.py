"""Child-process entry point for `cuboidmaps.blender.run_job`: python -m cuboidmaps.blender_job ARGS RESULT.

Imports the target, calls it with the JSON keyword arguments, writes the JSON result atomically.
Any exception exits non-zero with its traceback on stderr (the parent reports the tail).
On Linux the child asks the kernel to kill it when the process that started it dies, so a
driver killed with SIGKILL leaves no orphan render running.
"""
import importlib
import json
import os
import sys


def _die_with_parent() -> None:
    """PR_SET_PDEATHSIG(SIGKILL) on Linux; exits at once if the parent is already gone."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    parent = os.environ.get("CUBOIDMAPS_PARENT_PID")
    if parent and os.getppid() != int(parent):
        os._exit(1)


def main(argv) -> int:
    _die_with_parent()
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
