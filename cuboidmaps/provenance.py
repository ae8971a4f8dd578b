"""Provenance for derived data: which code, which dataset, which renderer made a file.

Every run folder (training), predictions index and result record carries these, so a number can
be traced to the exact inputs: `code_version()` (git commit of this checkout, "+dirty" when the
tracked files differ from it, else the package version), `dataset_identity(root)` (the dataset's
name and a digest of dataset.json and every home.json: two datasets with the same identity have
the same homes), `config_digest(cfg)` (a short digest of a JSON-able config, key order free), `source_digest(modules)`
(the code of some modules and everything of this package they import: what made a dataset's
bytes) and `package_version(dist)` (e.g. Blender's, without importing bpy).
"""
from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import io
import json
import os
import subprocess
import tokenize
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


# ---------------------------------------------------------------- what code made the bytes
def _module_file(name: str) -> Path | None:
    """The source file of module `name` if it is one of this package's (else None)."""
    if not (name == "cuboidmaps" or name.startswith("cuboidmaps.")):
        return None
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def _imports(path: Path, module: str) -> set[str]:
    """Module names `path` (module `module`) imports, relative imports resolved; for
    `from X import a, b` both X and X.a, X.b (a name may be a submodule)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _code_tokens(path: Path) -> bytes:
    """The file's code without comments, docstrings or blank lines: its tokens, so that a
    comment or docstring edit leaves the digest alone and every code edit changes it."""
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text)
    doc_at = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                doc_at.add((first.lineno, first.col_offset))
    skip = {tokenize.COMMENT, tokenize.NL, tokenize.ENCODING, tokenize.ENDMARKER}
    parts = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type in skip or (tok.type == tokenize.STRING and tok.start in doc_at):
            continue
        # layout tokens by kind only: indentation width is not meaning, nesting is
        parts.append(tokenize.tok_name[tok.type] if tok.type in (tokenize.INDENT, tokenize.DEDENT, tokenize.NEWLINE)
                     else tok.string)
    return "\x00".join(parts).encode("utf-8")


def source_digest(entry_modules: list[str], n: int = 16) -> dict:
    """{"digest", "files"}: a digest (n hex characters) of the code of `entry_modules` and
    every module of this package they import, transitively (static imports, read from the
    source, nothing is imported), and the files it covers (paths relative to the repository,
    sorted). Comments and docstrings are not part of it (see _code_tokens)."""
    todo = list(entry_modules)
    seen: dict[str, Path] = {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        f = _module_file(name)
        if f is None:
            continue
        seen[name] = f
        todo.extend(m for m in _imports(f, name) if m not in seen)
    h = hashlib.sha256()
    files = []
    for name in sorted(seen):
        rel = _relative(seen[name])
        files.append(rel)
        h.update(rel.encode() + b"\x00" + hashlib.sha256(_code_tokens(seen[name])).digest())
    return {"digest": h.hexdigest()[:n], "files": sorted(files)}


def _relative(path: Path) -> str:
    try:
        return path.resolve().relative_to(_REPO).as_posix()
    except ValueError:  # installed elsewhere (site-packages)
        return path.name


@functools.lru_cache(maxsize=None)
def package_version(dist: str) -> str | None:
    """The installed version of distribution `dist` (e.g. "bpy": Blender's version, read from
    the package metadata, so bpy is never imported here), or None if not installed."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(dist)
    except PackageNotFoundError:
        return None
