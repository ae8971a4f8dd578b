"""Child-process entry point for `cuboidmaps.blender.run_job`: python -m cuboidmaps.blender_job ARGS RESULT.

Imports the target, calls it with the JSON keyword arguments, writes the JSON result atomically.
An OSError (full disk, read-only folder) or a CuboidmapsError exits 3 with a one-line message as
the result; any other exception exits non-zero with its traceback on stderr (the parent
reports the tail).
On Linux the child asks the kernel to kill it when the process that started it dies, so a
driver killed with SIGKILL leaves no orphan render running.
While the parent records raise sites (the errors catalogue's recorder: the environment names a
file in CHILD_SITES_ENV), the child records its own and writes them there when
it exits, so an error raised only inside a Blender job counts as covered too.
"""
import importlib
import json
import os
import sys

#: set by the parent while its errors catalogue records (the test session): the file where the
#: child writes the raise sites it recorded, JSON [[file, line], ...]
CHILD_SITES_ENV = "CUBOIDMAPS_ERRORS_SITES"
#: a job that raised OSError or CuboidmapsError exits FAILED with {ERROR_KEY: {"kind",
#: "message"}} as its result: the parent reports that one line instead of a traceback
ERROR_KEY = "__cuboidmaps_error__"
FAILED = 3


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


def _fail(result_path: str, message: str, kind: str) -> int:
    """Write {ERROR_KEY: {"kind", "message"}} as the result and exit 3."""
    tmp = result_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump({ERROR_KEY: {"kind": kind, "message": message}}, fh)
    os.replace(tmp, result_path)
    return FAILED


def _record_errors():
    """While the parent records raise sites (the test session's errors catalogue: it names a
    file in CHILD_SITES_ENV), record this process's; returns (recorder, file) or None."""
    sites_path = os.environ.get(CHILD_SITES_ENV)
    if not sites_path:
        return None
    # imported by name, not by an import statement: the catalogue is test tooling that makes no
    # bytes, and provenance.source_digest (the synthetic dataset's identity) follows imports
    rec = importlib.import_module("cuboidmaps.errors_catalogue").Recorder()
    rec.install()
    return rec, sites_path


def _write_sites(recording) -> None:
    """The raise sites recorded in this process, for the parent to count (atomically)."""
    rec, sites_path = recording
    tmp = sites_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(sorted(rec.raised), fh)
    os.replace(tmp, sites_path)


def main(argv) -> int:
    _die_with_parent()
    recording = _record_errors()
    try:
        return _run(argv)
    finally:
        if recording is not None:
            _write_sites(recording)


def _run(argv) -> int:
    args_path, result_path = argv[1], argv[2]
    with open(args_path, encoding="utf-8") as fh:
        spec = json.load(fh)
    mod, fn = spec["target"].split(":")
    try:
        result = getattr(importlib.import_module(mod), fn)(**spec["kwargs"])
    except OSError as e:
        # a full disk or a read-only folder is the machine's state, not a bug: one line for
        # the parent (who reports it as the job's error), no traceback
        from cuboidmaps.errors import os_error_line

        return _fail(result_path, os_error_line(e), "OSError")
    except Exception as e:
        from cuboidmaps.errors import CuboidmapsError

        if not isinstance(e, CuboidmapsError):
            raise
        return _fail(result_path, "; ".join(str(p) for p in e.problems), type(e).__name__)
    tmp = result_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(result if result is not None else {}, fh)
    os.replace(tmp, result_path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
