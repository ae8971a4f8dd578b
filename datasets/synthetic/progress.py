"""A home's folders on the way to done: temporaries, per-panorama progress, the manifest.

Layout while home H is rendered by process P: `homes/.tmp-H-P/` holding `owner.json` (host,
pid, start time: cuboidmaps.owner), `panos/<camera>/` for each panorama already whole (written
in `panos/.tmp-<camera>/`, fsynced, then renamed: a panorama folder under its real name is
always complete) and the scratch render. When every panorama is whole, home.json and
truth.json are written, then `manifest.json` (sha256 and size of every file) last; owner.json
is removed and the folder is renamed to `homes/H/`.

A retried or resumed home keeps its progress: the next job for H claims the temporary of a
gone owner (renames it to its own name; of two claimants one rename wins), drops what is not a
whole panorama and renders only the panoramas it lacks. On resume the driver checks each
finished home against its manifest; a home whose files do not match is set aside as a
released temporary holding only its matching panoramas, and completed by the next job.
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from cuboidmaps import durable, owner, schema

TMP_PREFIX = ".tmp-"
MANIFEST_JSON = "manifest.json"
#: verify modes of a finished home on resume: every file's sha256, or only its size
VERIFY_MODES = ("hashes", "sizes")
_CHUNK = 1 << 20


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def _files(folder: Path) -> list[Path]:
    """Every file under `folder` except the manifest and the owner file, sorted."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name not in (MANIFEST_JSON, owner.OWNER_JSON))


def write_manifest(folder: str | os.PathLike) -> dict:
    """Write folder/manifest.json: {"files": {relative posix path: {"sha256", "bytes"}}}, last,
    after every other file of the home is durable. Returns the manifest."""
    folder = Path(folder)
    man = {"files": {p.relative_to(folder).as_posix(): {"sha256": file_sha256(p), "bytes": p.stat().st_size}
                     for p in _files(folder)}}
    schema.write_json(folder / MANIFEST_JSON, man)
    return man


def check_manifest(folder: str | os.PathLike, mode: str = "hashes") -> list[str]:
    """Relative paths of the files of a finished home that do not match its manifest (missing,
    other size, other sha256 with mode "hashes", or not listed); [MANIFEST_JSON] when the
    manifest itself is missing or unreadable. [] = the home is whole."""
    folder = Path(folder)
    if mode not in VERIFY_MODES:
        raise ValueError(f"mode must be one of {VERIFY_MODES}, got {mode!r}")
    v, probs = schema.read_json(folder / MANIFEST_JSON)
    if probs or not isinstance(v, dict) or not isinstance(v.get("files"), dict):
        return [MANIFEST_JSON]
    listed = v["files"]
    bad = []
    for rel, want in sorted(listed.items()):
        p = folder / rel
        try:
            size = p.stat().st_size
        except OSError:
            bad.append(rel)
            continue
        if not isinstance(want, dict) or size != want.get("bytes") or (
                mode == "hashes" and file_sha256(p) != want.get("sha256")):
            bad.append(rel)
    have = {p.relative_to(folder).as_posix() for p in _files(folder)}
    bad += sorted(have - set(listed))
    return bad


def temporaries(homes: Path, home: str | None = None) -> list[Path]:
    """The `.tmp-<home>-<pid>` folders under `homes` (of one home, or all), sorted."""
    if not homes.is_dir():
        return []
    pattern = f"{TMP_PREFIX}{home}-*" if home else f"{TMP_PREFIX}*"
    return sorted(p for p in homes.glob(pattern) if p.is_dir() and p.name.rsplit("-", 1)[-1].isdigit())


def whole_panoramas(tmp: Path) -> list[str]:
    """Camera ids whose panorama folder inside a temporary is whole (under its real name)."""
    panos = tmp / schema.PANOS_DIR
    if not panos.is_dir():
        return []
    return sorted(p.name for p in panos.iterdir() if p.is_dir() and not p.name.startswith("."))


def tidy(tmp: Path) -> None:
    """Remove from a temporary everything that is not a whole panorama or the owner file: the
    half-written panorama folders, the scratch renders, a half-finished home.json/truth.json."""
    for p in sorted(tmp.iterdir()):
        if p.name == owner.OWNER_JSON:
            continue
        if p.name == schema.PANOS_DIR and p.is_dir():
            for q in sorted(p.iterdir()):
                if q.name.startswith(".") or not q.is_dir():
                    _remove(q)
            continue
        _remove(p)
    durable.fsync_dir(tmp)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        try:
            p.unlink()
        except FileNotFoundError:
            pass


def _job_mark(dataset: Path) -> str:
    """What a temporary's panoramas were made for: the digest of dataset.json (the generator's
    identity: code, Blender, seed, resolution, samples, plan). Panoramas of another identity are
    never reused."""
    try:
        return hashlib.sha256((dataset / schema.DATASET_JSON).read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def claim(dataset: str | os.PathLike, home: str) -> tuple[Path, list[str]]:
    """The calling job's temporary for `home`: the stale temporary of the same dataset identity
    with the most whole panoramas, renamed to `.tmp-<home>-<pid>` and tidied, or a new one.
    Other stale temporaries of the home are removed. Writes owner.json. Returns (folder,
    camera ids already whole)."""
    dataset = Path(dataset)
    homes = dataset / schema.HOMES_DIR
    mine = homes / f"{TMP_PREFIX}{home}-{os.getpid()}"
    mark = _job_mark(dataset)
    # a folder already under my name was left by an earlier process with my pid (another
    # boot), or released to me by this process: gone either way, a candidate like the stale
    stale = [p for p in temporaries(homes, home) if p == mine or owner.folder_stale(p)]
    usable = [p for p in stale if (owner.read_owner(p) or {}).get("job") == mark]
    usable.sort(key=lambda p: (-len(whole_panoramas(p)), p != mine))
    got = None
    for p in usable:
        if p != mine:
            if mine.exists():
                _remove(mine)
            try:
                os.rename(p, mine)  # the claim: of two jobs renaming the same folder one wins
            except OSError:
                continue
        got = p
        break
    for p in stale:
        if p != got and p != mine:
            _remove(p)
    if got is None and mine.exists():
        _remove(mine)
    durable.make_dirs(mine)
    owner.write_owner(mine, job=mark, home=home)
    if got is not None:
        tidy(mine)
    durable.fsync_dir(homes)
    return mine, whole_panoramas(mine)


def finish_panorama(staging: Path, final: Path) -> None:
    """Move a panorama written in `staging` (panos/.tmp-<camera>) to its real name, durably."""
    durable.rename_dir(staging, final)


def finish_home(tmp: Path, final: Path) -> str:
    """Write the manifest, rename the temporary to the home's real name, then drop the owner
    file (kept until the rename, so a kill just before it leaves a claimable temporary; a kill
    just after leaves an owner file in the home, which `drop_owner_file` removes on resume).
    Returns "rendered", or "exists" when another run finished the same home first (same
    bytes; this temporary is removed)."""
    write_manifest(tmp)
    try:
        durable.rename_dir(tmp, final)
    except OSError:
        if not final.is_dir():
            raise
        shutil.rmtree(tmp)
        return "exists"
    drop_owner_file(final)
    return "rendered"


def drop_owner_file(home: Path) -> None:
    """Remove a finished home's owner file (not part of the dataset, nor of its manifest)."""
    f = home / owner.OWNER_JSON
    if f.exists():
        f.unlink()
        durable.fsync_dir(home)


def abandon(tmp: Path) -> None:
    """A failed attempt's clean-up (full disk, crash in Python): keep the whole panoramas for
    the next attempt and remove everything else; with none whole, the folder goes."""
    try:
        if not tmp.is_dir():
            return
        if whole_panoramas(tmp):
            tidy(tmp)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError:  # the clean-up must not hide why the attempt failed; the next one tidies
        pass


def set_aside(dataset: str | os.PathLike, home: str, bad: list[str]) -> Path:
    """A finished home that failed its manifest check becomes a released temporary that keeps
    only the panoramas none of whose files is in `bad` (driver side, before the jobs start).
    Returns the temporary."""
    dataset = Path(dataset)
    homes = dataset / schema.HOMES_DIR
    tmp = homes / f"{TMP_PREFIX}{home}-{os.getpid()}"
    # the released owner file first: killed before the rename, the resume drops it from the
    # home and sets the home aside again; killed after, the temporary is claimable
    owner.write_owner(homes / home, released=True, job=_job_mark(dataset), home=home)
    durable.rename_dir(homes / home, tmp)
    bad_panos = {Path(rel).parts[1] for rel in bad if len(Path(rel).parts) > 2 and Path(rel).parts[0] == schema.PANOS_DIR}
    for cam in bad_panos:
        _remove(tmp / schema.PANOS_DIR / cam)
    tidy(tmp)  # home.json, truth.json and the manifest go: the job writes them again
    return tmp


def tidy_stale(dataset: str | os.PathLike) -> dict:
    """Driver side: for every temporary whose owner is gone, keep its whole panoramas (tidied)
    when it belongs to this dataset's identity, else remove it. Returns {"removed": [names],
    "kept": {name: whole panoramas}}; temporaries of live owners (or other hosts) are left as
    they are."""
    dataset = Path(dataset)
    mark = _job_mark(dataset)
    removed, kept = [], {}
    for p in temporaries(dataset / schema.HOMES_DIR):
        if not owner.folder_stale(p):
            continue
        rec = owner.read_owner(p) or {}
        whole = whole_panoramas(p)
        if rec.get("job") != mark or not whole:
            _remove(p)
            removed.append(p.name)
            continue
        tidy(p)
        kept[p.name] = len(whole)
    return {"removed": removed, "kept": kept}
