"""Provenance for derived data: which code, which dataset, which renderer made a file.

Every run folder (training), predictions index and result record carries these, so a number can
be traced to the exact inputs: `code_version()` (git commit of this checkout, "+dirty" when the
tracked files differ from it, else the package version), `dataset_identity(root)` (the dataset's
name and a digest of dataset.json and every home.json: two datasets with the same identity have
the same homes), `config_digest(cfg)` (a short digest of a JSON-able config, key order free).
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from . import schema

_REPO = Path(__file__).resolve().parent.parent


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """'git:<commit>[+dirty]' of the checkout this package runs from, else 'cuboidmaps <version>'."""
    try:
        head = subprocess.run(["git", "-C", str(_REPO), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10)
        if head.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(_REPO), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10)
            return f"git:{head.stdout.strip()}" + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    from importlib.metadata import PackageNotFoundError, version
    try:
        return f"cuboidmaps {version('cuboidmaps')}"
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "cuboidmaps unknown"


def canonical_json(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def config_digest(cfg: Any, n: int = 16) -> str:
    """Hex digest (n characters) of a JSON-able value, independent of dict key order."""
    return hashlib.sha256(canonical_json(cfg)).hexdigest()[:n]


def dataset_identity(root: str | os.PathLike) -> dict:
    """{"name", "source", "digest"}: the digest covers dataset.json and every home's home.json
    (not the images: hashing gigabytes of panoramas per run would cost more than it tells)."""
    root = Path(root)
    meta = schema.load_dataset_meta(root)
    h = hashlib.sha256((root / schema.DATASET_JSON).read_bytes())
    for hdir in schema.home_dirs(root):
        h.update(hdir.name.encode())
        f = hdir / schema.HOME_JSON
        if f.is_file():
            h.update(f.read_bytes())
    return {"name": meta.name, "source": meta.source, "digest": h.hexdigest()[:16]}
