"""Who owns a temporary folder, and whether that owner is gone.

A temporary folder (a home being rendered) holds `owner.json`: the host name, the process id,
the process's start time (clock ticks after boot, /proc/PID/stat field 22) and the boot id. A
process id alone is not enough to call a folder stale: on another host sharing the filesystem
the same number is some other process (or none), and after a reboot or a wrap-around the number
is reused by an unrelated process. So a folder is stale only when its owner

- ran on this host and this boot, and its pid is dead (a zombie counts as dead) or is now a
  process with another start time; or
- ran on this host in an earlier boot (every process of that boot is gone); or
- released it (`released: true`: a folder handed on on purpose, e.g. a damaged home set aside
  to be completed by the next job).

A folder owned on another host is never stale from here: its owner cannot be asked. Without
owner.json (a folder made before its owner file was written, or by an older version), the pid
at the end of the folder's name (`<name>-<pid>`) on this host is the owner.
"""
from __future__ import annotations

import functools
import json
import os
import socket
from pathlib import Path

from . import schema

OWNER_JSON = "owner.json"


@functools.lru_cache(maxsize=1)
def boot_id() -> str | None:
    """This boot's random id (Linux), else None."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text(encoding="ascii").strip() or None
    except OSError:
        return None


def process_start(pid: int) -> int | None:
    """Start time of process `pid` in clock ticks after boot (Linux), None if unknown or dead."""
    try:
        with open(f"/proc/{int(pid)}/stat", encoding="ascii", errors="replace") as fh:
            # the command name (field 2) may hold spaces and parentheses: split after the last ")"
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def pid_alive(pid: int) -> bool:
    """Is process `pid` running? A zombie (dead, not yet reaped: an orphan's fate where the
    init process does not reap) counts as dead."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def this_process() -> dict:
    """{"host", "pid", "start", "boot"} of the calling process."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "start": process_start(pid), "boot": boot_id()}


def owner_gone(owner: dict) -> bool:
    """True when the process an owner record names is certainly not running (see module
    docstring); False when it runs, or may run (another host)."""
    if owner.get("released") is True:
        return True
    if owner.get("host") != socket.gethostname():
        return False
    if owner.get("boot") is not None and boot_id() is not None and owner["boot"] != boot_id():
        return True
    pid = owner.get("pid")
    if not isinstance(pid, int) or not pid_alive(pid):
        return True
    start = owner.get("start")
    now = process_start(pid)
    return start is not None and now is not None and start != now


def write_owner(folder: str | os.PathLike, *, released: bool = False, **extra) -> dict:
    """Write folder/owner.json naming the calling process (or released) plus `extra` fields."""
    rec = {**this_process(), **extra}
    if released:
        rec["released"] = True
    schema.write_json(Path(folder) / OWNER_JSON, rec)
    return rec


def read_owner(folder: str | os.PathLike) -> dict | None:
    """folder/owner.json as a dict, or None if missing or unreadable (a half-made folder)."""
    try:
        v = json.loads((Path(folder) / OWNER_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return v if isinstance(v, dict) else None


def folder_stale(folder: str | os.PathLike) -> bool:
    """Is this temporary folder's owner gone? By owner.json, else by the pid its name ends
    with (`<name>-<pid>`, this host); a folder named neither way is not ours to judge (False)."""
    rec = read_owner(folder)
    if rec is not None:
        return owner_gone(rec)
    try:
        pid = int(Path(folder).name.rsplit("-", 1)[1])
    except (IndexError, ValueError):
        return False
    return not pid_alive(pid)
