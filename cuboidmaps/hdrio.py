"""HDR I/O on OpenEXR: float32 and half, single- and multi-part files, full-decode validation.

Every read decodes the whole file (a truncated EXR opens fine and even reports its header; only
decoding finds the damage) and checks the values; every write goes to a temporary file in the
same folder, fsynced and renamed into place (`durable.atomic_path`), so a crash never leaves a partial
file under the real name.

Layouts understood on read:
- our own files: one part, channel group ``RGB`` (rgb.exr) or ``Z`` (depth.exr);
- Blender 5 multi-layer files: parts ``<ViewLayer>.Combined`` (RGBA) and ``<ViewLayer>.Depth``
  (``.Z``), and any other passes (e.g. ``IndexOB``) by name.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenEXR

from . import durable
from .conventions import BLENDER_BACKGROUND_DEPTH, HALF_MAX
from .errors import CuboidmapsError

_COMPRESSION = {
    "zip": OpenEXR.ZIP_COMPRESSION,
    "zips": OpenEXR.ZIPS_COMPRESSION,
    "piz": OpenEXR.PIZ_COMPRESSION,
    "none": OpenEXR.NO_COMPRESSION,
}


class ExrError(CuboidmapsError):
    """An EXR file that cannot be read, decoded, or holds values it must not."""


# ---------------------------------------------------------------- reading
def set_decode_threads(n: int) -> int:
    """Decode EXRs with `n` threads (OpenEXR's global pool; 0: on the calling thread only, the
    library's default). One 8K ZIP panorama decodes in about half the time on 2 threads. Returns
    the previous count."""
    old = OpenEXR.global_thread_count()
    if n != old:
        OpenEXR.set_global_thread_count(int(n))
    return old


def read_exr(path: str | os.PathLike) -> dict[str, dict[str, np.ndarray]]:
    """Decode every part and channel of an EXR file.

    Returns {part name: {channel (group) name: array}}; RGB(A) groups come back as (H, W, C),
    single channels as (H, W); dtype float32 or float16 as stored. Part names of single-part
    files are "" unless the file names them. Raises ExrError for a missing, non-EXR, truncated or
    corrupt file (never returns partially decoded data).
    """
    p = Path(path)
    if not p.is_file():
        raise ExrError(p, "", "file not found")
    try:
        with open(p, "rb") as fh:
            magic = fh.read(4)
    except OSError as e:
        raise ExrError(p, "", f"cannot be read ({e.strerror})") from None
    if magic != b"\x76\x2f\x31\x01":
        raise ExrError(p, "", "not an OpenEXR file (bad magic number)")
    try:
        f = OpenEXR.File(str(p))
        parts = list(f.parts)
        # the binding drops a part whose pixels it cannot read (it only prints a warning): count
        # the parts the headers declare, so a cut multi-part file (Blender's) is refused, not half read
        declared = len(OpenEXR.File(str(p), header_only=True).parts)
        out: dict[str, dict[str, np.ndarray]] = {}
        for i, part in enumerate(parts):
            name = part.name() or ""
            chans = {}
            for cname, ch in part.channels.items():
                px = ch.pixels
                if px is None:
                    raise ExrError(p, f"part {i} channel {cname}", "has no pixel data (truncated file?)")
                chans[cname] = px
            out[name if name not in out else f"{name}#{i}"] = chans
    except ExrError:
        raise
    except Exception as e:  # the binding raises plain RuntimeError / ValueError on damage
        raise ExrError(p, "", f"cannot be decoded: {e}") from None
    if not out:
        raise ExrError(p, "", "no image parts could be decoded (truncated or corrupt file)")
    if len(parts) < declared:
        raise ExrError(p, "", f"only {len(parts)} of its {declared} parts could be decoded (truncated or corrupt file)")
    return out


def _find_channel(parts: dict[str, dict[str, np.ndarray]], wanted: tuple[str, ...]):
    """First (part, channel, array) whose channel name, or its last dotted component, or its
    part name's last component, is in `wanted`."""
    for pname, chans in parts.items():
        for cname, arr in chans.items():
            last = cname.split(".")[-1]
            if cname in wanted or last in wanted or (cname == pname and pname.split(".")[-1] in wanted):
                return pname, cname, arr
    return None


def _check_finite(path, field: str, a: np.ndarray) -> None:
    # isfinite over the whole array is the cost of validation; only on failure do we pay for
    # counting and locating.
    if np.isfinite(a).all():
        return
    bad = ~np.isfinite(a)
    if bad.ndim == 3:
        bad_px = bad.any(axis=2)
    else:
        bad_px = bad
    i, j = np.unravel_index(int(np.argmax(bad_px)), bad_px.shape)
    n_nan = int(np.isnan(a).sum())
    n = int(bad.sum())
    raise ExrError(path, field, f"{n} non-finite values ({n_nan} NaN, {n - n_nan} inf), "
                                f"first at pixel (row {i}, col {j})")


def read_rgb(path: str | os.PathLike, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Read an HDR colour image: (H, W, 3) float32, scene-linear.

    Accepts our ``RGB`` files and Blender's ``ViewLayer.Combined`` (alpha dropped). Non-finite
    values raise ExrError with their count and first pixel unless `allow_nonfinite`.
    """
    parts = read_exr(path)
    hit = _find_channel(parts, ("RGB", "RGBA", "Combined"))
    if hit is None:
        names = {k: list(v) for k, v in parts.items()}
        raise ExrError(path, "channels", f"expected an RGB, RGBA or Combined channel group, found {names}")
    _, cname, arr = hit
    if arr.ndim != 3 or arr.shape[2] < 3:
        raise ExrError(path, cname, f"expected (H, W, 3 or 4) colour data, got shape {arr.shape}")
    rgb = arr[..., :3]
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if not allow_nonfinite:
        _check_finite(path, cname, rgb)
    return rgb


def read_depth(path: str | os.PathLike, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Read a depth panorama: (H, W) float32 metres along the ray; no-hit (Blender's 1e10 or
    inf) comes back as +inf. NaN raises ExrError (inf is the documented no-hit value) unless
    `allow_nonfinite`."""
    parts = read_exr(path)
    hit = _find_channel(parts, ("Z", "Depth", "depth", "Y"))
    if hit is None:
        names = {k: list(v) for k, v in parts.items()}
        raise ExrError(path, "channels", f"expected a Z (or Depth) channel, found {names}")
    _, cname, arr = hit
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise ExrError(path, cname, f"expected (H, W) depth, got shape {arr.shape}")
    # the decoded array is this call's own: edited in place, not copied (an 8K depth is 128 MB)
    d = arr if arr.dtype == np.float32 and arr.flags.writeable and arr.flags.c_contiguous \
        else np.array(arr, dtype=np.float32)
    np.copyto(d, np.float32(np.inf), where=d >= BLENDER_BACKGROUND_DEPTH * 0.999)
    if not allow_nonfinite and np.isnan(d).any():
        nan = np.isnan(d)
        i, j = np.unravel_index(int(np.argmax(nan)), nan.shape)
        raise ExrError(path, cname, f"{int(nan.sum())} NaN depth values, first at pixel (row {i}, col {j})")
    return d


def read_channel(path: str | os.PathLike, name: str) -> np.ndarray:
    """Read one named pass (e.g. Blender's ``IndexOB``) from any part: (H, W) array."""
    parts = read_exr(path)
    hit = _find_channel(parts, (name,))
    if hit is None:
        names = {k: list(v) for k, v in parts.items()}
        raise ExrError(path, "channels", f"expected a channel named {name!r}, found {names}")
    arr = hit[2]
    return arr[..., 0] if arr.ndim == 3 and arr.shape[2] == 1 else arr


# ---------------------------------------------------------------- writing
def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], *, half: bool = False,
              compression: str = "zip", parts: dict[str, dict[str, np.ndarray]] | None = None) -> Path:
    """Write an EXR atomically (temporary file in the same folder, then rename).

    channels: {name: (H, W) or (H, W, 3|4)} for a single-part file; or pass `parts`
    {part name: channels} for a multi-part file (as Blender writes). Values are stored float32,
    or float16 when `half` (refused, with the offending value, if any |value| > 65504, which half
    would turn into inf silently). Returns the final path.
    """
    p = Path(path)
    if compression not in _COMPRESSION:
        raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
    all_parts = parts if parts is not None else {"": channels}
    if not all_parts or any(not ch for ch in all_parts.values()):
        raise ValueError("write_exr needs at least one part with at least one channel")
    dtype = np.float16 if half else np.float32
    prepared: dict[str, dict[str, np.ndarray]] = {}
    shape = None
    for pname, chans in all_parts.items():
        prepared[pname] = {}
        for cname, a in chans.items():
            a = np.asarray(a)
            if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)):
                raise ValueError(f"{p}: channel {cname!r}: expected (H, W) or (H, W, 1|3|4), got {a.shape}")
            if a.ndim == 3 and a.shape[2] == 1:
                a = a[..., 0]
            if shape is None:
                shape = a.shape[:2]
            elif a.shape[:2] != shape:
                raise ValueError(f"{p}: channel {cname!r}: size {a.shape[:2]} differs from {shape}")
            if half:
                finite = np.isfinite(a)
                big = np.abs(np.where(finite, a, 0)) > HALF_MAX
                if big.any():
                    i = np.unravel_index(int(np.argmax(big)), big.shape)
                    raise ExrError(p, cname, f"value {float(a[i]):g} at {tuple(int(k) for k in i)} exceeds "
                                             f"the half-float maximum {HALF_MAX:g}; write float32 instead")
            prepared[pname][cname] = np.ascontiguousarray(a, dtype=dtype)
    header = {"compression": _COMPRESSION[compression], "type": OpenEXR.scanlineimage}
    # durable.atomic_path: a temporary in the same folder, fsynced, renamed, the folder fsynced;
    # removed on any failure (a full disk leaves no partial file behind)
    with durable.atomic_path(p) as tmp:
        try:
            if parts is None:
                OpenEXR.File(header, prepared[""]).write(str(tmp))
            else:
                ex = [OpenEXR.Part(dict(header), ch, name=name) for name, ch in prepared.items()]
                OpenEXR.File(ex).write(str(tmp))
        except (RuntimeError, ValueError) as e:  # the binding's word for a failed write (full disk, I/O)
            raise ExrError(p, "", f"cannot be written: {e}") from None
    return p


def write_rgb(path: str | os.PathLike, rgb: np.ndarray, *, half: bool = False) -> Path:
    """Write (H, W, 3) linear RGB as a one-part ``RGB`` EXR (float32, or half if it fits)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{path}: rgb must be (H, W, 3), got {rgb.shape}")
    return write_exr(path, {"RGB": rgb}, half=half)


def write_depth(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write (H, W) metres-along-the-ray depth as a one-part float32 ``Z`` EXR (inf = no hit)."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be (H, W), got {depth.shape}")
    return write_exr(path, {"Z": depth})


def exr_size(path: str | os.PathLike) -> tuple[int, int]:
    """(H, W) of an EXR, from a full decode (see module docstring for why not the header)."""
    parts = read_exr(path)
    arr = next(iter(next(iter(parts.values())).values()))
    return int(arr.shape[0]), int(arr.shape[1])
