"""Real spherical harmonics: basis, projection of a map, irradiance, a rendered diffuse sphere.

Basis (orthonormal over the sphere, index k = l^2 + l + m for l = 0..order, m = -l..l):
    Y_lm = sqrt(2) (-1)^m Re Y_l^m   (m > 0),   Y_l0,   sqrt(2) (-1)^m Im Y_l^|m|   (m < 0)
from scipy's complex Y_l^m (Condon-Shortley phase), so Y_00 = 1 / (2 sqrt(pi)) = 0.282095,
Y_1,-1 = 0.488603 y, Y_10 = 0.488603 z, Y_11 = 0.488603 x: the usual graphics table.
Directions are unit (..., 3) in whatever frame the coefficients are meant in.

Coefficients of a map L: L_lm = integral L(w) Y_lm(w) dw, here the solid-angle weighted sum over
the equirect's pixel centres (conventions.solid_angles), shape ((order+1)^2, 3), in the map's
units x steradians. Irradiance at normal n (Ramamoorthi & Hanrahan 2001):
    E(n) = sum_lm A_l L_lm Y_lm(n),  A_0 = pi, A_1 = 2 pi / 3, A_2 = pi / 4, A_odd>1 = 0,
    A_l = 2 pi (-1)^(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2^l ((l/2)!)^2)   (even l)
so a constant map L gives E = pi L. A diffuse (Lambertian) surface of albedo rho under it shows
radiance rho E / pi.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import scipy.special

from cuboidmaps import conventions as cv


def n_coefficients(order: int) -> int:
    """(order + 1)^2 basis functions up to band `order`."""
    return (int(order) + 1) ** 2


def basis(directions, order: int) -> np.ndarray:
    """Real SH basis at unit directions (..., 3) -> (..., (order+1)^2) float64 (module doc)."""
    d = np.asarray(directions, dtype=np.float64)
    polar = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    azimuth = np.arctan2(d[..., 1], d[..., 0])
    out = np.empty(d.shape[:-1] + (n_coefficients(order),), dtype=np.float64)
    for l in range(order + 1):
        for m in range(-l, l + 1):
            y = scipy.special.sph_harm_y(l, abs(m), polar, azimuth)
            if m > 0:
                v = math.sqrt(2.0) * (-1) ** m * y.real
            elif m < 0:
                v = math.sqrt(2.0) * (-1) ** m * y.imag
            else:
                v = y.real
            out[..., l * l + l + m] = v
    return out


def irradiance_factors(order: int) -> np.ndarray:
    """A_l of the cosine lobe for each coefficient (order+1)^2 (module doc), float64."""
    a = np.empty(n_coefficients(order))
    for l in range(order + 1):
        if l == 0:
            al = math.pi
        elif l == 1:
            al = 2.0 * math.pi / 3.0
        elif l % 2:
            al = 0.0
        else:
            al = (2.0 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1))
                  * math.factorial(l) / (2 ** l * math.factorial(l // 2) ** 2))
        a[l * l:(l + 1) * (l + 1)] = al
    return a


def projection_weights(height: int, width: int, order: int, to_frame=None) -> np.ndarray:
    """(H*W, (order+1)^2) float64: Y(w) * solid angle for every pixel of a world-aligned equirect,
    so coefficients = weights.T @ map.reshape(-1, 3). `to_frame` (3, 3), when given, rotates
    the world directions into the coefficients' frame (d_frame = to_frame @ d_world)."""
    if to_frame is None:
        b = world_basis(height, width, order).reshape(height, width, -1)
    else:
        b = basis(cv.rotate(cv.equirect_directions(height, width, dtype=np.float64), to_frame), order)
    w = cv.solid_angles(height, width)[:, None, None] * b
    return w.reshape(height * width, -1)


def project(envmap, order: int, to_frame=None) -> np.ndarray:
    """SH coefficients ((order+1)^2, 3) float64 of a world-aligned equirect map (H, W, 3)
    (solid-angle weighted sum; see `projection_weights` for `to_frame`)."""
    m = np.asarray(envmap, dtype=np.float64)
    w = projection_weights(m.shape[0], m.shape[1], order, to_frame)
    return w.T @ m.reshape(-1, 3)


def reconstruct(coefficients, height: int = 128, width: int = 256, from_frame=None) -> np.ndarray:
    """The map (H, W, 3) float64 of coefficients ((order+1)^2, 3), world-aligned. With
    `from_frame` (3, 3) the coefficients are in that frame (d_frame = from_frame @ d_world).
    Not clipped: a truncated series can dip below 0."""
    c = np.asarray(coefficients, dtype=np.float64)
    order = int(round(math.sqrt(c.shape[0]))) - 1
    d = cv.equirect_directions(height, width, dtype=np.float64)
    if from_frame is not None:
        d = cv.rotate(d, from_frame)
    return basis(d, order) @ c


def frame_to_world_z(coefficients, yaw: float) -> np.ndarray:
    """Coefficients ((order+1)^2, 3) of a function given in a frame turned by `yaw` (radians,
    counter-clockwise about z: the frame's x axis at world azimuth yaw, z shared) -> the same
    function's world coefficients. A turn about z mixes each (l, m), (l, -m) pair by m yaw:
        c_w[l, m]  = cos(m yaw) c_f[l, m] - sin(m yaw) c_f[l, -m]
        c_w[l, -m] = sin(m yaw) c_f[l, m] + cos(m yaw) c_f[l, -m]      (m > 0)
    `frame_to_world_z(c, -yaw)` is the inverse."""
    c = np.asarray(coefficients, dtype=np.float64)
    order = int(round(math.sqrt(c.shape[0]))) - 1
    out = c.copy()
    for l in range(1, order + 1):
        for m in range(1, l + 1):
            pos, neg = l * l + l + m, l * l + l - m
            cm, sm = math.cos(m * yaw), math.sin(m * yaw)
            out[pos] = cm * c[pos] - sm * c[neg]
            out[neg] = sm * c[pos] + cm * c[neg]
    return out


def mirror_x_signs(order: int) -> np.ndarray:
    """((order+1)^2,) float64 of +-1: the coefficients of f(-x, y, z) are these times f's
    (azimuth phi -> pi - phi: cos(m phi) takes (-1)^m, sin(m phi) takes -(-1)^m)."""
    out = np.ones(n_coefficients(order))
    for l in range(order + 1):
        for m in range(1, l + 1):
            out[l * l + l + m] = (-1.0) ** m
            out[l * l + l - m] = -((-1.0) ** m)
    return out


@functools.lru_cache(maxsize=4)
def world_basis(height: int, width: int, order: int) -> np.ndarray:
    """(H * W, (order+1)^2) float64 basis at a world-aligned equirect's pixel centres (cached:
    maps of one size reuse it; read-only)."""
    b = basis(cv.equirect_directions(height, width, dtype=np.float64), order).reshape(height * width, -1)
    b.setflags(write=False)
    return b


def irradiance(coefficients, normals) -> np.ndarray:
    """Irradiance E(n) (..., 3) at unit normals (..., 3) from coefficients ((order+1)^2, 3)."""
    c = np.asarray(coefficients, dtype=np.float64)
    order = int(round(math.sqrt(c.shape[0]))) - 1
    return basis(normals, order) @ (irradiance_factors(order)[:, None] * c)


def sphere_normals(size: int, view=(0.0, 1.0, 0.0), up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Normals of a unit sphere seen orthographically by a camera looking along `view`, image
    `size` x `size` (rows top to bottom along -up, columns left to right along view x up).
    Returns (normals (size, size, 3) float64, zero outside the disc; mask (size, size) bool)."""
    v = np.asarray(view, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    right = np.cross(v, u)
    t = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    y, x = np.meshgrid(-t, t, indexing="ij")
    r2 = x * x + y * y
    mask = r2 < 1.0
    z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    n = x[..., None] * right + y[..., None] * u - z[..., None] * v
    return np.where(mask[..., None], n, 0.0), mask


def sphere_render_matrix(size: int, order: int, albedo: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(M, (order+1)^2) float64 and the mask (size, size): radiance of a diffuse sphere of `albedo`
    at its M visible pixels = matrix @ coefficients (looking along +y, z up, as a viewer
    looks in through a passageway in its frame). Radiance = albedo E(n) / pi."""
    n, mask = sphere_normals(size)
    mat = basis(n[mask], order) * irradiance_factors(order) * (albedo / math.pi)
    return mat, mask
