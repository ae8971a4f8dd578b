"""The NI++ geometry warp: a source panorama seen from another point, through its depth.

The depth panorama becomes a triangle mesh (`build_mesh`): a grid of `rows x cols` vertices,
each the lifted point of one source pixel (geometry.lift_depth with the pose), two triangles per
grid cell, the grid wrapped across the seam and closed at each pole by a fan to the centroid of
the polar ring. It is a `trimesh.Trimesh`, cleaned with pymeshlab: triangles whose vertices'
distances from the source camera differ by more than `stretch * step` of the nearest (a triangle
bridging a depth edge: the near wall to the far room behind a door) are removed, so the warp
leaves a hole there instead of smearing the edge; then degenerate faces and unreferenced
vertices. Holes stay holes: a surface seen from its back, and the near side of a depth edge
between its last vertex and the edge, occlude without colour (`mesh_warp`).

`rasterize` draws the mesh into a world-aligned equirect at a query point with a z-buffer. Each
triangle is projected to the sphere around the point; its exact extent in longitude (the shortest
arc over its vertices, or every column when it holds a pole) and latitude (its vertices and the
highest / lowest points of its great-circle edges) gives the candidate pixels, and each pixel's
ray is intersected with the triangle in 3D (Moller-Trumbore), so coverage and depth are exact for
pixel centres (no 2D linearisation of the curved equirect edges), the seam and the poles
included. The nearest hit per pixel wins. The colour of a hit is the source panorama's colour in
the direction of the hit point from the source camera (bilinear, full resolution), so a coarse
mesh shapes the geometry without blurring the texture.

`splat` is the naive forward warp the thesis compares against (Fig. 4.1): every source pixel's
3D point drawn into its nearest target pixel, nearest point wins: holes where the target sees a
surface closer or more obliquely than the source did.

All positions world metres (z up), directions in the conventions' equirect frame; maps (H, W, 3)
float32 linear HDR.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pymeshlab
import trimesh

from cuboidmaps import conventions as cv
from cuboidmaps import geometry

#: Candidate (triangle, pixel) tests per vectorised batch: bounds the temporaries (~400 MB).
_BATCH = 400_000
#: Inclusive tolerance of the barycentric test, so pixels on a shared edge are not lost to rounding.
_BARY_EPS = 1e-9
#: A hit nearer than this (metres) to the query point is ignored (the point sits on a surface).
_T_MIN = 1e-6


@dataclass(frozen=True)
class MeshOptions:
    """rows x cols: the vertex grid over the depth panorama (one vertex per sampled pixel);
    stretch: a triangle is dropped when (max - min) / min of its vertices' distances from the
    source camera exceeds stretch * (pi / rows), the grid's angular step: a plane seen at
    incidence a has neighbouring distances differing by about step * tan(a) (diagonals by
    sqrt(2) more), so stretch 8 keeps surfaces seen up to ~80 degrees from their normal and
    drops the bridges across depth edges; clean=False keeps every triangle (tests, the bench)."""
    rows: int = 64
    cols: int = 128
    stretch: float = 8.0
    clean: bool = True

    def __post_init__(self):
        if self.rows < 2 or self.cols < 3:
            raise ValueError(f"mesh grid must be at least 2 x 3 vertices, got {self.rows} x {self.cols}")
        if not self.stretch > 0:
            raise ValueError(f"stretch must be > 0, got {self.stretch}")

    @property
    def threshold(self) -> float:
        return self.stretch * math.pi / self.rows


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """(F, 3) int64 faces of a rows x cols vertex grid (vertex r * cols + c) wrapped across the
    seam, plus a fan from the north pole vertex (index rows * cols) to row 0 and from the south
    pole vertex (rows * cols + 1) to the last row. Counter-clockwise seen from the camera inside."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    c1 = (c + 1) % cols
    a, b = r * cols + c, r * cols + c1            # this row: c, c + 1
    d, e = (r + 1) * cols + c, (r + 1) * cols + c1  # next row down
    quads = np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3), np.stack([b, d, e], -1).reshape(-1, 3)])
    cc = np.arange(cols)
    north = np.stack([np.full(cols, rows * cols), cc, (cc + 1) % cols], -1)
    last = (rows - 1) * cols
    south = np.stack([np.full(cols, rows * cols + 1), last + (cc + 1) % cols, last + cc], -1)
    return np.concatenate([quads, north, south]).astype(np.int64)


def grid_pixels(height: int, width: int, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Source pixel (row, column) indices the rows x cols vertex grid samples: the pixel under
    each grid cell's centre, (rows,) and (cols,) int64. A vertex is that pixel's exact 3D point,
    never an average across a depth edge."""
    ri = np.minimum(((np.arange(rows) + 0.5) * height / rows).astype(np.int64), height - 1)
    ci = np.minimum(((np.arange(cols) + 0.5) * width / cols).astype(np.int64), width - 1)
    return ri, ci


def build_mesh(depth: np.ndarray, camera_to_world: np.ndarray, options: MeshOptions = MeshOptions()) -> trimesh.Trimesh:
    """The depth panorama as a cleaned world-space triangle mesh.

    depth: (H, W) metres along each ray (inf / <= 0: no surface); camera_to_world: (4, 4).
    Returns a trimesh.Trimesh (vertices (V, 3) float64 world metres, faces (F, 3) int64);
    metadata["camera"] is the source camera centre (3,), metadata["removed_stretched"] the
    number K of triangles removed across depth edges, metadata["occluders"] (K, 3, 3) what
    stands for them in the z-buffer, colourless (see mesh_warp): each removed triangle with its
    vertices pulled in along their source rays to the nearest one's distance, i.e. the near
    surface going on to its edge past its last grid vertex. (The removed triangles themselves,
    "skirts" along the source's rays, are not kept as occluders: from another room they cut
    across free space the source merely did not see, and hid walls it did see; measured on the
    demo homes, they blanked whole views.)
    """
    depth = np.asarray(depth, dtype=np.float32)
    pose = np.asarray(camera_to_world, dtype=np.float64)
    camera = pose[:3, 3].copy()
    # a grid finer than the panorama would repeat pixels (degenerate triangles): at most its size
    rows, cols = min(options.rows, depth.shape[0]), min(options.cols, depth.shape[1])
    options = replace(options, rows=rows, cols=cols)
    ri, ci = grid_pixels(depth.shape[0], depth.shape[1], rows, cols)
    pts = geometry.lift_depth(depth, pose)[ri][:, ci].reshape(-1, 3).astype(np.float64)
    valid = np.isfinite(pts).all(axis=1)
    grid_valid = valid.reshape(options.rows, options.cols)
    poles = []
    for ring, ok in ((pts[:options.cols], grid_valid[0]), (pts[-options.cols:], grid_valid[-1])):
        # the ring's centroid: on the ceiling / floor plane when the ring is, and on the pole's ray
        poles.append(ring[ok].mean(axis=0) if ok.any() else np.full(3, np.nan))
    pts = np.concatenate([pts, np.asarray(poles)])
    valid = np.isfinite(pts).all(axis=1)
    faces = grid_faces(options.rows, options.cols)
    faces = faces[valid[faces].all(axis=1)]
    # vertices without a surface are parked at the camera (finite for pymeshlab), then dropped
    # as unreferenced
    pts[~valid] = camera
    dist = np.linalg.norm(pts - camera, axis=1)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=faces.astype(np.int32), v_scalar_array=dist))
    n0 = ms.current_mesh().face_number()
    occluders = np.zeros((0, 3, 3))
    if options.clean and n0:
        # q0..q2: each face vertex's distance from the source camera (the vertex quality)
        ms.compute_selection_by_condition_per_face(
            condselect=f"(max(q0,max(q1,q2)) - min(q0,min(q1,q2))) > {options.threshold!r} * min(q0,min(q1,q2))")
        selected = ms.current_mesh().face_selection_array()
        stretched = pts[faces[selected]]
        # every vertex pulled along its source ray to the nearest vertex's distance: the near
        # surface's unseen continuation up to its edge
        d = np.linalg.norm(stretched - camera, axis=-1, keepdims=True)
        occluders = camera + (stretched - camera) * (d.min(axis=1, keepdims=True) / d)
        ms.meshing_remove_selected_faces()
        ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    mesh = trimesh.Trimesh(vertices=m.vertex_matrix().astype(np.float64), faces=m.face_matrix().astype(np.int64),
                           process=False)
    mesh.metadata.update(camera=camera, occluders=occluders, removed_stretched=len(occluders), options=options)
    return mesh


# ---------------------------------------------------------------- rasterising
@dataclass
class Raster:
    """A z-buffered mesh seen from a point: depth (H, W) float64 metres from the point along
    each pixel's ray (inf: no surface), face (H, W) int64 (-1: none), hit (H, W, 3) float64
    world points (NaN where none)."""
    depth: np.ndarray
    face: np.ndarray
    hit: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels the mesh covers."""
        return self.face >= 0


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _ray_hits(origin, dirs, a, e1, e2):
    """Moller-Trumbore for rays from `origin` (3,) along dirs (N, 3) against triangles
    (a, e1 = b - a, e2 = c - a, each (N, 3)): (t (N,), inside (N,) bool)."""
    pvec = _cross(dirs, e2)
    det = _dot(e1, pvec)
    ok = np.abs(det) > 1e-15
    inv = 1.0 / np.where(ok, det, 1.0)
    tvec = origin - a
    u = _dot(tvec, pvec) * inv
    qvec = _cross(tvec, e1)
    v = _dot(dirs, qvec) * inv
    t = _dot(e2, qvec) * inv
    inside = ok & (u >= -_BARY_EPS) & (v >= -_BARY_EPS) & (u + v <= 1.0 + _BARY_EPS) & (t > _T_MIN)
    return t, inside


def _pixel_extents(tri: np.ndarray, point: np.ndarray, height: int, width: int):
    """Per triangle (F, 3, 3) world: the candidate pixel box seen from `point`:
    (row0, row1, col0, ncols), rows inclusive, columns col0 .. col0 + ncols - 1 taken mod width."""
    v = tri - point
    u = v / np.linalg.norm(v, axis=-1, keepdims=True)
    x, y = cv.direction_to_pixel(u, height, width)  # (F, 3) each; x in [0, W)
    # a vertex on the pole's axis has no longitude: it takes another vertex's, since the edges
    # from it are meridians
    at_pole = np.abs(u[..., 2]) > 1.0 - 1e-12
    x = np.where(at_pole, np.where(at_pole[:, :1], np.where(at_pole[:, 1:2], x[:, 2:3], x[:, 1:2]), x[:, :1]), x)
    ymin, ymax = y.min(axis=1), y.max(axis=1)
    # each great-circle edge may bulge towards a pole beyond its end points
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = u[:, i], u[:, j]
        n = _cross(a, b)
        nn = np.linalg.norm(n, axis=-1)
        good = nn > 1e-12
        n = n / np.where(good, nn, 1.0)[:, None]
        for sign in (1.0, -1.0):
            # the circle's highest (sign +1) or lowest point: the pole's direction minus its
            # component along the circle's normal
            top = np.zeros_like(n)
            top[:, 2] = sign
            e = top - n * (sign * n[:, 2:3])
            en = np.linalg.norm(e, axis=-1)
            ok = good & (en > 1e-12)
            e = e / np.where(ok, en, 1.0)[:, None]
            on_arc = ok & (_dot(_cross(a, e), n) >= 0) & (_dot(_cross(e, b), n) >= 0)
            ey = (0.5 - np.arcsin(np.clip(e[:, 2], -1, 1)) / np.pi) * height
            ymin = np.where(on_arc, np.minimum(ymin, ey), ymin)
            ymax = np.where(on_arc, np.maximum(ymax, ey), ymax)
    # longitude: the shortest arc holding the three vertices (the complement of the largest gap)
    s = np.sort(x, axis=1)
    gaps = np.stack([s[:, 1] - s[:, 0], s[:, 2] - s[:, 1], s[:, 0] + width - s[:, 2]], axis=1)
    big = gaps.argmax(axis=1)
    x0 = np.choose(big, [s[:, 1], s[:, 2], s[:, 0]])
    x1 = np.choose(big, [s[:, 0] + width, s[:, 1] + width, s[:, 2]])
    # a triangle around a pole spans every longitude, from the pole to its far edge
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    for sign in (1.0, -1.0):
        up = np.zeros_like(a)
        up[:, 2] = sign
        _, around = _ray_hits(point, up, a, e1, e2)
        if sign > 0:
            ymin = np.where(around, 0.0, ymin)
        else:
            ymax = np.where(around, float(height), ymax)
        x0 = np.where(around, 0.0, x0)
        x1 = np.where(around, float(width), x1)
    eps = 1e-6  # pixel units: a centre on the boundary stays a candidate
    row0 = np.clip(np.ceil(ymin - 0.5 - eps), 0, height - 1).astype(np.int64)
    row1 = np.clip(np.floor(ymax - 0.5 + eps), -1, height - 1).astype(np.int64)
    col0 = np.ceil(x0 - 0.5 - eps).astype(np.int64)
    col1 = np.floor(x1 - 0.5 + eps).astype(np.int64)
    ncols = np.clip(col1 - col0 + 1, 0, width)
    return row0, row1, col0 % width, ncols


def _triangle_planes(tri: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Moller-Trumbore with the origin fixed at `point`, folded per triangle: for a ray along d,
    det = d . m0, u * det = d . m1, v * det = d . m2 and t * det = k, so a (triangle, pixel) test
    costs three dot products. Returns (F, 10) float64: m0, m1, m2 (3 each) and k."""
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    tvec = point - a
    qvec = _cross(tvec, e1)
    return np.concatenate([_cross(e2, e1), _cross(e2, tvec), qvec, _dot(e2, qvec)[:, None]], axis=1)


def _hits_folded(dirs: np.ndarray, planes: np.ndarray):
    """(t (N,), inside (N,) bool) of rays dirs (N, 3) against folded triangles planes (N, 10)."""
    det = dirs[:, 0] * planes[:, 0] + dirs[:, 1] * planes[:, 1] + dirs[:, 2] * planes[:, 2]
    ud = dirs[:, 0] * planes[:, 3] + dirs[:, 1] * planes[:, 4] + dirs[:, 2] * planes[:, 5]
    vd = dirs[:, 0] * planes[:, 6] + dirs[:, 1] * planes[:, 7] + dirs[:, 2] * planes[:, 8]
    ok = np.abs(det) > 1e-15
    inv = 1.0 / np.where(ok, det, 1.0)
    u, v, t = ud * inv, vd * inv, planes[:, 9] * inv
    inside = ok & (u >= -_BARY_EPS) & (v >= -_BARY_EPS) & (u + v <= 1.0 + _BARY_EPS) & (t > _T_MIN)
    return t, inside


def rasterize(triangles: np.ndarray, point, height: int, width: int) -> Raster:
    """Z-buffer triangles (F, 3, 3) world metres into a world-aligned (height, width) equirect
    centred at `point` (3,): every pixel centre's ray is intersected exactly with each triangle
    whose spherical extent holds it, the nearest hit kept (ties: the lower index)."""
    point = np.asarray(point, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    npix = height * width
    dirs = geometry.equirect_rays(height, width, dtype=np.float64)[1].reshape(npix, 3)
    best_t = np.full(npix, np.inf)
    best_f = np.full(npix, -1, dtype=np.int64)
    if len(tri):
        row0, row1, col0, ncols = _pixel_extents(tri, point, height, width)
        count = np.maximum(row1 - row0 + 1, 0) * ncols
        keep = np.flatnonzero(count > 0)
        planes = _triangle_planes(tri, point)
        # batches of whole triangles, each under _BATCH candidates (a huge one goes alone)
        csum = np.cumsum(count[keep])
        cuts = np.searchsorted(csum, np.arange(_BATCH, csum[-1] if len(csum) else 0, _BATCH), side="left")
        lo = 0
        for hi in [*np.unique(cuts).tolist(), len(keep)]:
            if hi <= lo:
                continue
            faces = keep[lo:hi]
            lo = hi
            n = count[faces]
            f = np.repeat(faces, n)
            local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
            nc = ncols[f]
            r = row0[f] + local // nc
            c = (col0[f] + local % nc) % width
            pix = r * width + c
            t, inside = _hits_folded(dirs[pix], planes[f])
            pix, t, f = pix[inside], t[inside], f[inside]
            # the batch's nearest per pixel (ties: lower face), then merged with the buffer
            order = np.lexsort((f, t, pix))
            pix, t, f = pix[order], t[order], f[order]
            first = np.r_[True, pix[1:] != pix[:-1]]
            pix, t, f = pix[first], t[first], f[first]
            closer = (t < best_t[pix]) | ((t == best_t[pix]) & (f < best_f[pix]))
            best_t[pix[closer]] = t[closer]
            best_f[pix[closer]] = f[closer]
    hit = point + dirs * np.where(best_f >= 0, best_t, np.nan)[:, None]
    return Raster(depth=best_t.reshape(height, width), face=best_f.reshape(height, width),
                  hit=hit.reshape(height, width, 3))


def colour_at(points: np.ndarray, panorama: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """The source panorama's colour (bilinear) in the direction of world points (..., 3) from its
    camera: (..., 3) float32; NaN points give NaN."""
    pose = np.asarray(camera_to_world, dtype=np.float64)
    local = cv.rotate(np.asarray(points, dtype=np.float64) - pose[:3, 3], pose[:3, :3].T)
    ok = np.isfinite(local).all(axis=-1) & (np.linalg.norm(np.nan_to_num(local), axis=-1) > 0)
    out = np.full(local.shape, np.nan, dtype=np.float32)
    if ok.any():
        out[ok] = geometry.sample_directions(panorama, local[ok])
    return out


@dataclass
class Warp:
    """The source panorama warped to a point: rgb (H, W, 3) float32 linear HDR, 0 where
    uncovered; mask (H, W) bool, the pixels the source saw; depth (H, W) float32 metres from the
    point (inf where uncovered)."""
    rgb: np.ndarray
    mask: np.ndarray
    depth: np.ndarray

    def coverage(self) -> float:
        """Solid-angle-weighted fraction of the sphere covered, in [0, 1]."""
        w = cv.solid_angles(*self.mask.shape)[:, None]
        return float((self.mask * w).sum() / (w.sum() * self.mask.shape[1]))


def facing_both(triangles: np.ndarray, camera, point) -> np.ndarray:
    """(F,) bool: the point sees each triangle (F, 3, 3) from the same side as the source camera
    did, i.e. it sees the side the source saw (strictly: a point in the triangle's plane does not)."""
    n = _cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    side_camera = _dot(np.asarray(camera, dtype=np.float64) - triangles[:, 0], n)
    side_point = _dot(np.asarray(point, dtype=np.float64) - triangles[:, 0], n)
    return side_camera * side_point > 0


def clean_panorama(panorama: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 with non-finite and negative values set to 0 (a panorama read with
    allow_nonfinite may hold them where no surface was hit)."""
    p = np.asarray(panorama, dtype=np.float32)
    return np.where(np.isfinite(p) & (p > 0), p, np.float32(0.0)).astype(np.float32)


def mesh_warp(mesh: trimesh.Trimesh, panorama: np.ndarray, camera_to_world: np.ndarray, point,
              height: int, width: int) -> Warp:
    """The source panorama (H0, W0, 3) seen from `point` through `mesh` (build_mesh of its
    depth): a world-aligned (height, width) Warp.

    The occluders of the triangles removed across depth edges (build_mesh) stay in the z-buffer
    without colour: where one is the nearest, the pixel is a hole. Without them, a ray into the
    strip of near surface between its last grid vertex and the edge would go on to the far
    surface behind and show it through. A triangle the point sees from behind (the source saw
    its other side: the back of a wall between the two rooms) occludes the same way,
    colourless: the side the point sees was never seen."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    occ = np.asarray(mesh.metadata.get("occluders", np.zeros((0, 3, 3))), dtype=np.float64)
    ras = rasterize(np.concatenate([tri, occ]), point, height, width)
    rgb = colour_at(ras.hit, clean_panorama(panorama), camera_to_world)
    front = np.append(facing_both(tri, np.asarray(camera_to_world, dtype=np.float64)[:3, 3], point), False)
    mask = ras.mask & (ras.face < len(tri)) & front[np.where(ras.face < len(tri), ras.face, -1)]
    mask &= np.isfinite(rgb).all(axis=-1)
    rgb = np.where(mask[..., None], rgb, np.float32(0.0)).astype(np.float32)
    return Warp(rgb=rgb, mask=mask, depth=np.where(mask, ras.depth, np.inf).astype(np.float32))


def splat(panorama: np.ndarray, depth: np.ndarray, camera_to_world: np.ndarray, point,
          height: int, width: int) -> Warp:
    """The naive forward warp: each source pixel's 3D point (geometry.lift_depth) into the
    target pixel its direction from `point` falls in, the nearest point per pixel kept (ties:
    the lower source pixel index). Returns a world-aligned (height, width) Warp."""
    pts = geometry.lift_depth(depth, camera_to_world).reshape(-1, 3).astype(np.float64)
    rgb = clean_panorama(panorama).reshape(-1, 3)
    ok = np.isfinite(pts).all(axis=1)
    v = pts[ok] - np.asarray(point, dtype=np.float64)
    dist = np.linalg.norm(v, axis=1)
    near = dist > _T_MIN
    v, dist, src = v[near], dist[near], np.flatnonzero(ok)[near]
    x, y = cv.direction_to_pixel(v, height, width)
    pix = np.minimum(y.astype(np.int64), height - 1) * width + np.minimum(x.astype(np.int64), width - 1)
    order = np.lexsort((src, dist, pix))
    pix, dist, src = pix[order], dist[order], src[order]
    first = np.r_[True, pix[1:] != pix[:-1]] if len(pix) else np.zeros(0, bool)
    out = np.zeros((height * width, 3), np.float32)
    d = np.full(height * width, np.inf, np.float32)
    mask = np.zeros(height * width, bool)
    out[pix[first]] = rgb[src[first]]
    d[pix[first]] = dist[first]
    mask[pix[first]] = True
    return Warp(rgb=out.reshape(height, width, 3), mask=mask.reshape(height, width), depth=d.reshape(height, width))
