"""Adapters: predictions made elsewhere (another repository, another machine) read back as maps.

Each adapter reads one file per query from a folder ROOT (option "root") and turns it into the
project's map: (128, 256, 3) float32, linear, in the dataset's stored HDR units, world-aligned
equirect (cuboidmaps.conventions). A missing or wrong-sized file raises CuboidmapsError naming the
file, so the predict loop records it for that query and scores the others. docs/methods.md gives
each folder layout and the sources of each convention.

- `equirect-folder`: ROOT/<query_id>.exr or .hdr, any method's HDR equirect map at the query's
  point, world-aligned in one of three frames (option "frame"): "blender" (ours, which is
  Blender's equirect world map), "py360convert" or "structured3d" (the map's pixels follow that
  tool's frame, conventions.to_py360convert / to_structured3d, with the world's coordinates given
  to the tool unconverted). Option "size" "HxW" (default 128x256) is the size the files must have.
- `lighthouse`: ROOT/<query_id>.png (8-bit, as Lighthouse's interiornet_test.py writes it;
  inverse-tone-mapped with the dataset's white point, thesis §4.1) or .exr (linear, already in the
  dataset's units), 120 x 240 in Lighthouse's convention (`lighthouse_directions`).
- `li2020`: ROOT/<query_id>.npz holding Li et al. 2020's per-pixel spherical Gaussians of the
  query's input image (the LDR crop): "sg" (84, R, C), "normal" (h, w, 3), optional "c_light";
  the 12 lobes of the pixel the query's point projects to, in that pixel's local frame, evaluated
  over the sphere (`li2020_map`).

Options arrive from `--option KEY=VALUE` (parsed as JSON where they parse), so each adapter
accepts strings as well as numbers.
"""
from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio, schema
from cuboidmaps.envmap import panorama_as_map
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.labeling.model_inputs import GAMMA, inverse_tone_map, tone_map

from .method import Method, MethodInfo, Query
from .sg import sg_eval

OUTPUT = (128, 256)
FRAMES = ("blender", "py360convert", "structured3d")
#: Lighthouse's map size (env_height x env_width in lighthouse/interiornet_test.py).
LIGHTHOUSE_SIZE = (120, 240)
#: Li et al. 2020: 12 lobes; its `_envmapSG<n>.npy` stacks axis (3 per lobe), lamb, weight (3 per lobe).
LI_LOBES = 12
LI_CHANNELS = LI_LOBES * 3 + LI_LOBES + LI_LOBES * 3


def white_point(dataset: Path) -> float:
    """The dataset's LDR white point (thresholds.light_min: the crops' tone mapping,
    labeling/model_inputs.py), in stored HDR units."""
    return float(schema.load_dataset_meta(dataset).thresholds.light_min)


def parse_size(v, where: str) -> tuple[int, int]:
    """"HxW", [H, W] or (H, W) -> (H, W) positive ints."""
    try:
        if isinstance(v, str):
            h, w = (int(x) for x in v.lower().split("x"))
        else:
            h, w = (int(x) for x in v)
    except (ValueError, TypeError):
        raise UsageError(None, where, f"expected HxW (e.g. 128x256), got {v!r}") from None
    if h < 1 or w < 1:
        raise UsageError(None, where, f"expected positive sizes, got {v!r}")
    return h, w


def _root(root, name: str) -> Path:
    if root is None or root == "":
        raise UsageError(None, "--option root", f"{name} reads predictions from a folder: give "
                                                f"--option root=FOLDER (layout in docs/methods.md)")
    p = Path(str(root))
    if not p.is_dir():
        raise UsageError(p, "--option root", "no such folder")
    return p


def _find(root: Path, query_id: str, exts: tuple[str, ...]) -> Path:
    for ext in exts:
        p = root / f"{query_id}{ext}"
        if p.is_file():
            return p
    raise CuboidmapsError(root / f"{query_id}{exts[0]}", "", f"missing: no prediction file for query {query_id} "
                                                            f"(looked for {', '.join(query_id + e for e in exts)})")


def read_hdr_image(path: Path) -> np.ndarray:
    """(H, W, 3) float32 linear RGB of an OpenEXR (hdrio) or Radiance .hdr (OpenCV) file."""
    if path.suffix.lower() == ".exr":
        return hdrio.read_rgb(path)
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    if img is None or img.ndim != 3:
        raise CuboidmapsError(path, "", "not a readable Radiance .hdr image")
    rgb = np.ascontiguousarray(img[..., ::-1], dtype=np.float32)
    if not np.isfinite(rgb).all():
        raise CuboidmapsError(path, "", "non-finite values")
    return rgb


def _check_shape(path: Path, img: np.ndarray, size: tuple[int, int]) -> None:
    if img.shape[:2] != tuple(size):
        raise CuboidmapsError(path, "size", f"wrong size: {img.shape[0]}x{img.shape[1]}, expected "
                                            f"{size[0]}x{size[1]}")


def adapter_info(inputs: tuple[str, ...], description: str, reference: str) -> MethodInfo:
    """Every adapter: trains nothing, answers with our 128 x 256 map; `inputs` are what the
    method that made the files read."""
    return MethodInfo(inputs=inputs, trains=False, output=OUTPUT, kind="adapter", description=description,
                      reference=reference)


class _Adapter(Method):
    """Shared construction: a root folder and options checked at create time."""
    options_known: tuple[str, ...] = ("root",)

    def __init__(self, **options):
        unknown = sorted(set(options) - set(self.options_known))
        if unknown:
            raise UsageError(None, "--option", f"{self.name}: unknown option(s) {', '.join(unknown)}; known: "
                                               f"{', '.join(self.options_known)}")
        self.root = _root(options.get("root"), self.name)
        self.options = dict(options)
        self._white: dict[Path, float] = {}

    def white(self, query: Query) -> float:
        if query.dataset not in self._white:
            self._white[query.dataset] = white_point(query.dataset)
        return self._white[query.dataset]


# ---------------------------------------------------------------- equirect-folder
def frame_directions(world_dirs: np.ndarray, frame: str) -> np.ndarray:
    """Directions (..., 3) at which to read a map made in `frame` to see the world directions
    world_dirs: the map's pixel with our-layout direction d shows the tool-frame direction
    to_tool(d), and the tool was given world coordinates unconverted, so world w is shown at
    d = from_tool(w)."""
    if frame == "blender":
        return world_dirs
    if frame == "py360convert":
        return cv.from_py360convert(world_dirs)
    if frame == "structured3d":
        return cv.from_structured3d(world_dirs)
    raise UsageError(None, "--option frame", f"expected one of {', '.join(FRAMES)}, got {frame!r}")


def resample_equirect(img: np.ndarray, height: int, width: int, frame: str = "blender") -> np.ndarray:
    """A world-aligned equirect `img` (H', W', 3) in `frame`, as our world-aligned map
    (height, width, 3) float32: area-averaged first when larger, then bilinear along directions."""
    if frame == "blender":
        if img.shape[:2] == (height, width):  # already our map: resampling on its own grid is the identity
            return np.array(img, dtype=np.float32)
        return panorama_as_map(img, np.eye(4), height, width)
    import cv2

    src = np.asarray(img, dtype=np.float32)
    if src.shape[0] > height or src.shape[1] > width:
        src = cv2.resize(src, (width, height), interpolation=cv2.INTER_AREA)
    d = frame_directions(cv.equirect_directions(height, width, dtype=np.float64), frame)
    return geometry.sample_directions(src, d).astype(np.float32)


class EquirectFolder(_Adapter):
    name = "equirect-folder"
    info = adapter_info(("point",), "any method's HDR equirect map per query from a folder (EXR or .hdr), in our, "
                                    "py360convert's or Structured3D's frame",
                        "docs/methods.md (folder layout); conventions.py converters")
    options_known = ("root", "frame", "size", "scale")

    def __init__(self, **options):
        super().__init__(**options)
        self.frame = str(options.get("frame", "blender"))
        if self.frame not in FRAMES:
            raise UsageError(None, "--option frame", f"expected one of {', '.join(FRAMES)}, got {self.frame!r}")
        self.size = parse_size(options.get("size", f"{OUTPUT[0]}x{OUTPUT[1]}"), "--option size")
        self.scale = float(options.get("scale", 1.0))
        if not (self.scale > 0 and math.isfinite(self.scale)):
            raise UsageError(None, "--option scale", f"expected a positive number, got {options.get('scale')!r}")

    def predict(self, query: Query) -> np.ndarray:
        path = _find(self.root, query.query_id, (".exr", ".hdr"))
        img = read_hdr_image(path)
        _check_shape(path, img, self.size)
        if (img < 0).any():
            raise CuboidmapsError(path, "", f"{int((img < 0).sum())} negative values")
        return resample_equirect(img * np.float32(self.scale), *self.info.output, frame=self.frame)


# ---------------------------------------------------------------- lighthouse
def lighthouse_directions(height: int = LIGHTHOUSE_SIZE[0], width: int = LIGHTHOUSE_SIZE[1]) -> np.ndarray:
    """(height, width, 3) directions of Lighthouse's map samples in its env frame (x right, y up,
    z forward): row i at polar angle phi = i pi / (H - 1) from +y, column j at theta = 1.5 pi -
    2 pi j / (W - 1) (lighthouse/geometry/projector.py `spherical_cubevol_resample`: linspace grids,
    both poles and the seam sampled), d = (cos theta sin phi, cos phi, sin theta sin phi)."""
    phi = np.linspace(0.0, np.pi, height)[:, None]
    theta = np.linspace(1.5 * np.pi, -0.5 * np.pi, width)[None, :]
    return np.stack(np.broadcast_arrays(np.cos(theta) * np.sin(phi), np.cos(phi) + 0 * theta,
                                        np.sin(theta) * np.sin(phi)), axis=-1)


def upright_basis(yaw: float) -> np.ndarray:
    """(3, 3) rows: right, up, forward (world) of an upright camera whose forward is at world
    azimuth `yaw`."""
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return np.array([[f[1], -f[0], 0.0], [0.0, 0.0, 1.0], f])


def lighthouse_to_world_map(img: np.ndarray, yaw: float, height: int, width: int) -> np.ndarray:
    """Lighthouse's (120, 240, 3) map of an upright env camera looking at world azimuth `yaw`,
    as our world-aligned map (height, width, 3) float32: each of our pixel centres' world
    direction w goes to the env frame (x = w.right, y = w.up, z = w.forward), to Lighthouse's
    (phi, theta) and fractional sample indices, read bilinearly (OpenCV's remap puts samples at
    integer coordinates, as Lighthouse's lattice does)."""
    import cv2

    h, w = img.shape[:2]
    dirs = cv.equirect_directions(height, width, dtype=np.float64)
    e = cv.rotate(dirs, upright_basis(yaw))  # rows of the basis: world -> env frame
    phi = np.arccos(np.clip(e[..., 1], -1.0, 1.0))
    theta = np.arctan2(e[..., 2], e[..., 0])  # (-pi, pi]
    theta = np.where(theta < -0.5 * np.pi, theta + 2 * np.pi, theta)  # Lighthouse's (-pi/2, 3 pi/2]
    rows = (phi / np.pi * (h - 1)).astype(np.float32)
    cols = ((1.5 * np.pi - theta) / (2 * np.pi) * (w - 1)).astype(np.float32)
    src = np.asarray(img, dtype=np.float32)
    out = cv2.remap(src, cols, rows, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.maximum(out, 0.0).astype(np.float32)


def input_yaw(query: Query) -> float:
    """World azimuth of the input (crop) camera's view: the source pose applied to the crop's
    (yaw, pitch), projected on the horizontal."""
    fwd, _, _ = geometry.view_basis(float(query.pair["yaw"]), float(query.pair["pitch"]))
    w = cv.rotate(fwd, query.pose[:3, :3])
    return math.atan2(float(w[1]), float(w[0]))


class Lighthouse(_Adapter):
    name = "lighthouse"
    info = adapter_info(("ldr_crop", "pose", "point"), "Lighthouse (Srinivasan et al. 2020) 120x240 maps per query "
                        "from a folder, LDR PNG inverse-tone-mapped or linear EXR",
                        "Srinivasan et al., CVPR 2020; google-research/google-research lighthouse/")
    options_known = ("root", "yaw")

    def __init__(self, **options):
        super().__init__(**options)
        y = options.get("yaw", "input")
        if y != "input":
            try:
                y = float(y)
            except (TypeError, ValueError):
                raise UsageError(None, "--option yaw", f"expected 'input' or radians, got {y!r}") from None
        self.yaw = y

    def read(self, query: Query) -> np.ndarray:
        """The query's Lighthouse map (120, 240, 3) float32 in the dataset's HDR units."""
        path = _find(self.root, query.query_id, (".png", ".exr"))
        if path.suffix == ".exr":
            img = hdrio.read_rgb(path)
            _check_shape(path, img, LIGHTHOUSE_SIZE)
            if (img < 0).any():
                raise CuboidmapsError(path, "", f"{int((img < 0).sum())} negative values")
            return img
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if raw is None:
            raise CuboidmapsError(path, "", "not a readable PNG")
        _check_shape(path, raw, LIGHTHOUSE_SIZE)
        return inverse_tone_map(raw[..., ::-1], self.white(query))

    def predict(self, query: Query) -> np.ndarray:
        yaw = input_yaw(query) if self.yaw == "input" else float(self.yaw)
        return lighthouse_to_world_map(self.read(query), yaw, *self.info.output)


# ---------------------------------------------------------------- li2020
def crop_camera(query: Query) -> tuple[np.ndarray, np.ndarray, float, int]:
    """The input crop's pinhole camera: (centre (3,) world, basis (3, 3) rows right, up, forward
    in the world, horizontal fov radians, size S) from the pair's yaw, pitch, fov, crop_size
    and the source pose (geometry.perspective_directions' convention)."""
    fwd, right, up = geometry.view_basis(float(query.pair["yaw"]), float(query.pair["pitch"]))
    R = query.pose[:3, :3]
    basis = np.stack([cv.rotate(right, R), cv.rotate(up, R), cv.rotate(fwd, R)])
    return query.pose[:3, 3].astype(np.float64), basis, float(query.pair["fov"]), int(query.pair["crop_size"])


def project_to_crop(query: Query, point) -> tuple[float, float, bool]:
    """Continuous pixel (x, y) of a world point in the crop (pixel centres at k + 0.5) and
    whether it falls inside the image in front of the camera."""
    centre, basis, fov, size = crop_camera(query)
    rel = np.asarray(point, dtype=np.float64) - centre
    r, u, f = (float(basis[k] @ rel) for k in range(3))
    if f <= 1e-9:
        return size / 2.0, size / 2.0, False
    t = math.tan(fov / 2.0)
    x = (r / f / t + 1.0) / 2.0 * size
    y = (1.0 - u / f / t) / 2.0 * size
    return x, y, bool(0.0 <= x < size and 0.0 <= y < size)


def li_local_frame(normal) -> np.ndarray:
    """(3, 3) rows camx, camy, n of Li et al.'s per-pixel frame in its camera frame (x right,
    y up, z towards the viewer): camy = up (0, 1, 0) made orthogonal to the normal, camx =
    -(camy x n) (models.py `renderingLayer.forwardEnv`; Li normalises camx by its L1 norm, a
    length only: we use the unit vector)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / max(np.linalg.norm(n), 1e-12)
    up = np.array([0.0, 1.0, 0.0])
    y = up - (up @ n) * n
    if np.linalg.norm(y) < 1e-6:  # a normal along the camera's up: any perpendicular will do
        y = np.array([0.0, 0.0, 1.0]) - n[2] * n
    y /= np.linalg.norm(y)
    x = -np.cross(y, n)
    x /= np.linalg.norm(x)
    return np.stack([x, y, n])


def li_lobes(sg_pixel: np.ndarray, c_light: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pixel's 84 raw values (axis 3 x 12, lamb 12, weight 3 x 12, as `_envmapSG<n>.npy`
    stacks the decoders' outputs) -> axes (12, 3) in the local frame, sharpness (12,), rgb
    (12, 3): lamb = tan(pi / 2 * 0.999 raw), weight = tan(pi / 2 * 0.999 raw) * c_light
    (models.py `output2env.output2env`; testReal.py scales the maps by cLight)."""
    v = np.asarray(sg_pixel, dtype=np.float64).reshape(-1)
    axes = v[:3 * LI_LOBES].reshape(LI_LOBES, 3)
    lamb = np.tan(np.pi / 2 * 0.999 * np.clip(v[3 * LI_LOBES:4 * LI_LOBES], 0.0, 1.0))
    weight = np.tan(np.pi / 2 * 0.999 * np.clip(v[4 * LI_LOBES:].reshape(LI_LOBES, 3), 0.0, 1.0)) * float(c_light)
    on = weight.max(axis=1) > 0  # a lobe with no weight adds nothing, whatever its axis
    if (np.linalg.norm(axes[on], axis=1) < 1e-12).any():
        raise CuboidmapsError(None, "sg", f"lobe {int(np.flatnonzero(on & (np.linalg.norm(axes, axis=1) < 1e-12))[0])} "
                                          f"has weight but a zero axis")
    return axes[on], lamb[on], weight[on]


def li2020_map(sg_pixel, normal, cam_basis: np.ndarray, hdr_scale: float, height: int, width: int,
               c_light: float = 1.0) -> np.ndarray:
    """Li et al.'s lobes of one pixel as our world-aligned map (height, width, 3) float32.

    cam_basis: (3, 3) rows right, up, forward (world) of the input camera; Li's camera frame is
    (right, up, -forward). A world direction w is taken to Li's camera frame, then to the pixel's
    local frame (`li_local_frame`), where the lobes are summed (baselines.sg.sg_eval). Li predicts
    the hemisphere about the normal; the lobes are evaluated over the whole sphere (a map at a
    point in free space needs both halves; the lobes' tails are the natural extension).
    hdr_scale: from Li's linear units to the dataset's (`Li2020.hdr_scale`)."""
    axes, lamb, weight = li_lobes(sg_pixel, c_light)
    li_cam = np.stack([cam_basis[0], cam_basis[1], -cam_basis[2]])  # rows: Li camera axes in the world
    to_local = li_local_frame(normal) @ li_cam  # world -> local, rows
    d = cv.rotate(cv.equirect_directions(height, width, dtype=np.float64), to_local)
    return (sg_eval(d, axes, lamb, weight) * hdr_scale).astype(np.float32)


class Li2020(_Adapter):
    name = "li2020"
    info = adapter_info(("ldr_crop", "pose", "point"), "Li et al. 2020 per-pixel spherical Gaussians (12 lobes) at "
                        "the query's pixel of the input crop, evaluated into a map, inverse-tone-mapped",
                        "Li et al., CVPR 2020; lzqsd/InverseRenderingOfIndoorScene")
    options_known = ("root",)

    def read(self, query: Query) -> dict[str, Any]:
        path = _find(self.root, query.query_id, (".npz",))
        try:
            with np.load(path) as z:
                data = {k: np.asarray(z[k]) for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as e:  # an .npz is a zip: a cut copy is BadZipFile
            raise CuboidmapsError(path, "", f"not a readable .npz ({type(e).__name__})") from None
        for key in ("sg", "normal"):
            if key not in data:
                raise CuboidmapsError(path, key, f"missing array {key!r} (layout in docs/methods.md)")
        sg = data["sg"][0] if data["sg"].ndim == 4 and data["sg"].shape[0] == 1 else data["sg"]
        if sg.ndim != 3 or sg.shape[0] != LI_CHANNELS:
            raise CuboidmapsError(path, "sg", f"wrong size: {tuple(data['sg'].shape)}, expected "
                                              f"({LI_CHANNELS}, R, C) (12 lobes)")
        nrm = data["normal"]
        if nrm.ndim != 3 or nrm.shape[2] != 3:
            raise CuboidmapsError(path, "normal", f"wrong size: {tuple(nrm.shape)}, expected (h, w, 3)")
        c_light = float(np.asarray(data.get("c_light", 1.0)).reshape(-1)[0])
        for key, a in (("sg", sg), ("normal", nrm), ("c_light", np.asarray(c_light))):
            if not np.isfinite(a).all():
                raise CuboidmapsError(path, key, "non-finite values")
        if c_light <= 0:
            raise CuboidmapsError(path, "c_light", f"must be > 0, got {c_light}")
        return {"path": path, "sg": sg, "normal": nrm, "c_light": c_light}

    def hdr_scale(self, query: Query) -> float:
        """Li's radiance is linear in its input's units: the LDR crop / 255, divided by its maximum,
        to the power 2.2 (testReal.py). Our crop is 255 (hdr / white)^(1 / 2.2), so hdr =
        white * (max / 255)^2.2 * Li's value: the inverse tone mapping of labeling/model_inputs."""
        m = float(query.crop_ldr.max()) / 255.0
        return self.white(query) * max(m, 1.0 / 255.0) ** GAMMA

    def pixel(self, query: Query) -> tuple[float, float, bool]:
        return project_to_crop(query, query.point)

    def predict(self, query: Query) -> np.ndarray:
        data = self.read(query)
        _, basis, _, size = crop_camera(query)
        x, y, _inside = self.pixel(query)
        # the cell holding the point; a point outside the image takes the nearest border cell
        fx, fy = min(max(x / size, 0.0), 1.0 - 1e-9), min(max(y / size, 0.0), 1.0 - 1e-9)
        sg, nrm = data["sg"], data["normal"]
        cell = sg[:, int(fy * sg.shape[1]), int(fx * sg.shape[2])]
        normal = nrm[int(fy * nrm.shape[0]), int(fx * nrm.shape[1])]
        if np.linalg.norm(normal) < 1e-6:
            raise CuboidmapsError(data["path"], "normal", f"zero normal at the query's pixel ({x:.1f}, {y:.1f})")
        try:
            return li2020_map(cell, normal, basis, self.hdr_scale(query), *self.info.output, c_light=data["c_light"])
        except CuboidmapsError as e:
            raise CuboidmapsError(data["path"], e.field, e.message) from None

    def representation(self, query: Query) -> dict | None:
        x, y, inside = self.pixel(query)
        return {"adapter": self.name, "pixel": [round(x, 3), round(y, 3)], "inside_image": inside}


# ---------------------------------------------------------------- example predictions
def example_pattern(world_dirs: np.ndarray, white: float) -> np.ndarray:
    """A smooth positive test map over world directions (..., 3) -> (..., 3) float32: radiance
    (1 + x, 1 + y, 1 + z) * white / 4, so every axis is told apart and nothing is zero."""
    return ((1.0 + np.asarray(world_dirs, dtype=np.float64)) * (white / 4.0)).astype(np.float32)


def write_example(name: str, query: Query, root: Path) -> Path:
    """Writes a valid prediction file for `query` under root in adapter `name`'s layout (the
    pattern of `example_pattern`, world-aligned): the folder layouts of docs/methods.md made
    concrete, used by the tests and `cuboidmaps bench methods`. Returns the file's path."""
    import cv2

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    white = white_point(query.dataset)
    if name == EquirectFolder.name:
        d = cv.equirect_directions(*OUTPUT, dtype=np.float64)
        return hdrio.write_rgb(root / f"{query.query_id}.exr", example_pattern(d, white))
    if name == Lighthouse.name:
        e = lighthouse_directions()
        w = cv.rotate(e, upright_basis(input_yaw(query)).T)  # env frame -> world
        path = root / f"{query.query_id}.png"
        cv2.imwrite(str(path), tone_map(example_pattern(w, white), white)[..., ::-1])
        return path
    if name == Li2020.name:
        # one lobe per cell along the local normal, the others off; normals facing the camera
        sg = np.zeros((LI_CHANNELS, 4, 4), dtype=np.float32)
        sg[2] = 1.0  # lobe 0 axis (0, 0, 1): the normal
        sg[3 * LI_LOBES] = 0.3  # lobe 0 lamb (raw)
        sg[4 * LI_LOBES:4 * LI_LOBES + 3] = 0.2  # lobe 0 weight (raw, grey)
        normal = np.zeros((8, 8, 3), dtype=np.float32)
        normal[..., 2] = 1.0
        path = root / f"{query.query_id}.npz"
        np.savez(path, sg=sg[None], normal=normal, c_light=np.float32(1.0))
        return path
    raise UsageError(None, "name", f"no example layout for adapter {name!r}")
