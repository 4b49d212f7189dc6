"""A deterministic CPU ray caster for scenes of analytic primitives, compiled (numba).

Per camera it returns RGB (uint8), a ground-truth label image (LABEL_* values) and depth
(float32 metres along the optical axis). Cameras are pinholes with +z forward, x right,
y down; shading is Lambertian with ambient light and a specular highlight on the pepper,
plus optional Gaussian pixel noise seeded by the caller. Each pixel's ray is cast once
against the background plane and every primitive (the target ellipsoid, the stem
cylinder, the leaf discs) whose pixel box holds the pixel: the pixels inside the tangent
cone of a sphere around the primitive, so a primitive outside its box could only be
missed. The nearest hit is shaded, noised and rounded in the same compiled pass.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from mts_eval.geometry import focal_lengths
from mts_eval.model import (
    LABEL_BACKGROUND,
    LABEL_OCCLUDER,
    LABEL_STEM,
    LABEL_TARGET,
    leaf_frame,
)

SPECULAR, SHININESS = 0.35, 40  # the pepper's highlight: 0.35 (half-vector . normal)^40


@lru_cache(maxsize=8)
def pixel_rays(width: int, height: int, fov_x: float, fov_y: float) -> NDArray[np.float64]:
    """3 x (H*W) ray directions in the camera frame, z = 1."""
    fx, fy = focal_lengths((width, height), (fov_x, fov_y))
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([(u - width / 2) / fx, (v - height / 2) / fy, np.ones_like(u)])
    return rays.reshape(3, -1)


NOISE_BANK = 8
_NO_NOISE = np.zeros((0, 0, 0, 3), np.float32)  # a bank of no frames


@lru_cache(maxsize=4)
def _noise_bank(shape: tuple[int, ...]) -> NDArray[np.float32]:
    """A fixed bank of standard-normal frames (seed 0), so noise costs one addition."""
    return np.random.default_rng(0).standard_normal((NOISE_BANK, *shape), dtype=np.float32)


def noise_choice(rng: np.random.Generator) -> tuple[int, int, int]:
    """Which bank frame a view's unit Gaussian pixel noise is, and whether it is flipped
    upside down and left to right: drawn from ``rng``."""
    return int(rng.integers(NOISE_BANK)), int(rng.integers(2)), int(rng.integers(2))


def _pack(scene: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The scene as two float arrays the compiled pass reads: ``fixed`` (target centre,
    radii and colour; stem base, radius, length and colour; background x and its two
    colours; the unit light; ambient) and ``leaves`` (one row per leaf: centre, unit
    normal, in-plane axes e1 and e2, semi-axes a and b, colour)."""
    tgt, stem, bg = scene["target"], scene["stem"], scene["background"]
    light = np.asarray(scene["light"], float)
    fixed = np.concatenate(
        [
            tgt["centre"], tgt["radii"], tgt["colour"],
            stem["base"], [stem["radius"], stem["length"]], stem["colour"],
            [bg["x"]], bg["colour"], bg["colour2"],
            light / np.linalg.norm(light), [scene["ambient"]],
        ]
    ).astype(np.float64)  # fmt: skip
    rows = [
        np.concatenate([occ["centre"], *leaf_frame(occ), occ["axes"], occ["colour"]])
        for occ in scene["occluders"]
    ]
    leaves = np.array(rows, np.float64).reshape(-1, 17)
    return fixed, leaves


INF = math.inf
# offsets in ``fixed`` (see _pack)
TARGET_COLOUR, STEM_BASE, STEM_COLOUR = 6, 9, 14
BG_X, BG_COLOUR, BG_COLOUR2, LIGHT, AMBIENT = 17, 18, 21, 24, 27


@numba.njit(cache=True, nogil=True, inline="always")
def _hit_target(o, d, f):
    """Depth of the ray o + t d (3-tuples) at the target ellipsoid (centre f[0:3], radii
    f[3:6])."""
    ox, oy, oz = (o[0] - f[0]) / f[3], (o[1] - f[1]) / f[4], (o[2] - f[2]) / f[5]
    dx, dy, dz = d[0] / f[3], d[1] / f[4], d[2] / f[5]
    a = dx * dx + dy * dy + dz * dz
    b = 2.0 * (dx * ox + dy * oy + dz * oz)
    cc = ox * ox + oy * oy + oz * oz - 1.0
    disc = b * b - 4.0 * a * cc
    if disc < 0.0:
        return INF
    t = (-b - math.sqrt(disc)) / (2.0 * a)
    return t if t > 0.0 else INF


@numba.njit(cache=True, nogil=True, inline="always")
def _hit_stem(o, d, f):
    """Depth at the stem: a vertical cylinder (base f[9:12], radius f[12], length f[13])."""
    ox, oy = o[0] - f[9], o[1] - f[10]
    a = d[0] * d[0] + d[1] * d[1]
    b = 2.0 * (ox * d[0] + oy * d[1])
    cc = ox * ox + oy * oy - f[12] * f[12]
    disc = b * b - 4.0 * a * cc
    if disc < 0.0 or a <= 0.0:
        return INF
    t = (-b - math.sqrt(disc)) / (2.0 * a)
    z = o[2] + t * d[2] - f[11]
    return t if t > 0.0 and 0.0 <= z <= f[13] else INF


@numba.njit(cache=True, nogil=True, inline="always")
def _hit_leaf(o, d, L, j):
    """Depth at leaf j: the elliptic disc of row j of ``leaves`` (L)."""
    denom = L[j, 3] * d[0] + L[j, 4] * d[1] + L[j, 5] * d[2]
    if denom == 0.0:
        return INF
    t = (L[j, 0] - o[0]) * L[j, 3] + (L[j, 1] - o[1]) * L[j, 4] + (L[j, 2] - o[2]) * L[j, 5]
    t /= denom
    if not t > 0.0:
        return INF
    rx, ry, rz = o[0] + d[0] * t - L[j, 0], o[1] + d[1] * t - L[j, 1], o[2] + d[2] * t - L[j, 2]
    u = L[j, 6] * rx + L[j, 7] * ry + L[j, 8] * rz
    v = L[j, 9] * rx + L[j, 10] * ry + L[j, 11] * rz
    return t if (u / L[j, 12]) ** 2 + (v / L[j, 13]) ** 2 <= 1.0 else INF


@numba.njit(cache=True, nogil=True, inline="always")
def _mix(f, w, i):
    """Channel i of the background's two colours mixed by w (float32, as numpy did)."""
    a, b = np.float32(f[BG_COLOUR + i]), np.float32(f[BG_COLOUR2 + i])
    return float(b + w * (a - b))


@numba.njit(cache=True, nogil=True, inline="always")
def _shade(o, d, depth, k, f, leaves):
    """The colour (r, g, b in 0..1) of the surface k hit at ``depth``."""
    if depth == INF:  # the sky: the background's second colour
        return f[BG_COLOUR2], f[BG_COLOUR2 + 1], f[BG_COLOUR2 + 2]
    px, py, pz = o[0] + d[0] * depth, o[1] + d[1] * depth, o[2] + d[2] * depth
    if k == 2 + leaves.shape[0]:  # the background plane's two-colour pattern (float32)
        p1, p2 = np.float32(py), np.float32(pz)
        s1 = np.float32(math.sin(p1 * np.float32(53.0)))
        s2 = np.float32(math.sin(p2 * np.float32(41.0) + p1 * np.float32(11.0)))
        w = np.float32(0.5) + np.float32(0.5) * s1 * s2
        return _mix(f, w, 0), _mix(f, w, 1), _mix(f, w, 2)
    if k == 0:
        nx = (px - f[0]) / (f[3] * f[3])
        ny = (py - f[1]) / (f[4] * f[4])
        nz = (pz - f[2]) / (f[5] * f[5])
        c0, c1, c2 = f[TARGET_COLOUR], f[TARGET_COLOUR + 1], f[TARGET_COLOUR + 2]
    elif k == 1:
        nx, ny, nz = px - f[STEM_BASE], py - f[STEM_BASE + 1], 0.0
        c0, c1, c2 = f[STEM_COLOUR], f[STEM_COLOUR + 1], f[STEM_COLOUR + 2]
    else:
        nx, ny, nz = leaves[k - 2, 3], leaves[k - 2, 4], leaves[k - 2, 5]
        c0, c1, c2 = leaves[k - 2, 14], leaves[k - 2, 15], leaves[k - 2, 16]
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    dn = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    vx, vy, vz = -d[0] / dn, -d[1] / dn, -d[2] / dn
    if k >= 2:  # both sides of a leaf are lit
        s = nx * vx + ny * vy + nz * vz
        sign = 1.0 if s > 0 else -1.0 if s < 0 else 0.0
        nx, ny, nz = nx * sign, ny * sign, nz * sign
    lx, ly, lz = f[LIGHT], f[LIGHT + 1], f[LIGHT + 2]
    lam = min(max(lx * nx + ly * ny + lz * nz, 0.0), 1.0)
    amb = f[AMBIENT]
    spec = 0.0
    if k == 0:  # the pepper's highlight, on the half vector of light and view
        hx, hy, hz = lx + vx, ly + vy, lz + vz
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
        hx, hy, hz = hx / hn, hy / hn, hz / hn
        h = min(max(hx * nx + hy * ny + hz * nz, 0.0), 1.0)
        spec = SPECULAR * h**SHININESS
    shade = amb + (1.0 - amb) * lam
    return c0 * shade + spec, c1 * shade + spec, c2 * shade + spec


@numba.njit(cache=True, nogil=True, inline="always")
def _ray(R, rays, px):
    """Pixel px's ray in the world frame (R times its camera-frame ray), as a 3-tuple."""
    x, y, z = rays[0, px], rays[1, px], rays[2, px]
    return (
        R[0, 0] * x + R[0, 1] * y + R[0, 2] * z,
        R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
        R[2, 0] * x + R[2, 1] * y + R[2, 2] * z,
    )


@numba.njit(cache=True, nogil=True)
def _slopes(a, z, rho):
    """The least and greatest a / z over a sphere of radius ``rho`` at (a, z) in a plane
    through the camera (z > rho): the slopes of the two tangents from the origin."""
    root = rho * math.sqrt(a * a + z * z - rho * rho)
    den = z * z - rho * rho
    return (a * z - root) / den, (a * z + root) / den


@numba.njit(cache=True, nogil=True)
def _boxes(R, o, f, leaves, fx, fy, width, height):
    """Per primitive (0 the target, 1 the stem, 2 + j leaf j) the pixels whose rays can
    reach it, as columns u0..u1 and rows v0..v1 (an empty range where none can): those
    inside the tangent cone of a sphere that holds the primitive, widened by a pixel. A
    sphere reaching behind the image plane's side of the camera keeps every pixel."""
    n = 2 + leaves.shape[0]
    box = np.empty((n, 4), np.int64)
    for j in range(n):
        if j == 0:
            cx, cy, cz = f[0], f[1], f[2]
            rho = max(abs(f[3]), abs(f[4]), abs(f[5]))
        elif j == 1:
            cx, cy, cz = f[9], f[10], f[11] + 0.5 * f[13]
            rho = math.sqrt(f[12] * f[12] + 0.25 * f[13] * f[13])
        else:
            cx, cy, cz = leaves[j - 2, 0], leaves[j - 2, 1], leaves[j - 2, 2]
            rho = max(abs(leaves[j - 2, 12]), abs(leaves[j - 2, 13]))
        rho = rho * (1.0 + 1e-6) + 1e-9
        wx, wy, wz = cx - o[0], cy - o[1], cz - o[2]  # the centre in the camera frame
        x = R[0, 0] * wx + R[1, 0] * wy + R[2, 0] * wz
        y = R[0, 1] * wx + R[1, 1] * wy + R[2, 1] * wz
        z = R[0, 2] * wx + R[1, 2] * wy + R[2, 2] * wz
        box[j, 0], box[j, 1], box[j, 2], box[j, 3] = 0, width - 1, 0, height - 1
        if not z > rho:  # (also where the pose is not finite)
            continue
        for axis, (a, focal, size) in enumerate(((x, fx, width), (y, fy, height))):
            lo, hi = _slopes(a, z, rho)
            first = min(max(lo * focal + 0.5 * size - 0.5, -2.0), size + 1.0)
            last = min(max(hi * focal + 0.5 * size - 0.5, -2.0), size + 1.0)
            box[j, 2 * axis] = max(math.floor(first) - 1, 0)
            box[j, 2 * axis + 1] = min(math.ceil(last) + 1, size - 1)
    return box


@numba.njit(cache=True, nogil=True)
def _nearest_row(R, o, rays, width, v, u0, u1, box, f, leaves, dirs, depth, k):
    """Depth and index of the nearest surface for pixels u0..u1 of row v (0 the target,
    1 the stem, 2 + j leaf j, 2 + len(leaves) the background plane; depth inf: nothing
    is hit), into ``depth`` and ``k`` with each pixel's world ray into ``dirs`` (indexed
    by u). The background first, then each primitive in that order over the pixels of
    its box only: outside it, its test could only miss."""
    for u in range(u0, u1 + 1):
        d = _ray(R, rays, v * width + u)
        dirs[u, 0], dirs[u, 1], dirs[u, 2] = d
        depth[u] = (f[BG_X] - o[0]) / d[0] if d[0] > 0.0 else INF
        k[u] = 2 + leaves.shape[0]
    for j in range(2 + leaves.shape[0]):
        if not box[j, 2] <= v <= box[j, 3]:
            continue
        for u in range(max(box[j, 0], u0), min(box[j, 1], u1) + 1):
            d = (dirs[u, 0], dirs[u, 1], dirs[u, 2])
            if j == 0:
                t = _hit_target(o, d, f)
            elif j == 1:
                t = _hit_stem(o, d, f)
            else:
                t = _hit_leaf(o, d, leaves, j - 2)
            if t < depth[u]:
                depth[u], k[u] = t, j


@numba.njit(cache=True, nogil=True)
def _cast(R, o, rays, box, f, leaves, bank, choice, sigma, rgb, labels, depth):
    """Every pixel's nearest surface, its label, depth and colour: rgb (H x W x 3) in
    0..255, rounded after adding ``sigma`` times the noise frame ``choice`` (frame,
    upside down, left to right) of ``bank`` where ``sigma`` > 0."""
    label_of = np.array([LABEL_TARGET, LABEL_STEM, LABEL_OCCLUDER, LABEL_BACKGROUND], np.uint8)
    bg = 2 + leaves.shape[0]
    height, width = labels.shape
    frame, flip_v, flip_u = choice
    dirs = np.empty((width, 3))
    t_row, k_row = np.empty(width), np.empty(width, np.int64)
    for v in range(height):
        _nearest_row(R, o, rays, width, v, 0, width - 1, box, f, leaves, dirs, t_row, k_row)
        nv = height - 1 - v if flip_v else v
        for u in range(width):
            t, k = t_row[u], k_row[u]
            col = _shade(o, (dirs[u, 0], dirs[u, 1], dirs[u, 2]), t, k, f, leaves)
            labels[v, u] = label_of[0 if k == 0 else 1 if k == 1 else 3 if k == bg else 2]
            depth[v, u] = 0.0 if t == INF else t
            nu = width - 1 - u if flip_u else u
            for i in range(3):
                c = np.float32(col[i]) * np.float32(255.0)
                if sigma > 0:
                    c = c + bank[frame, nv, nu, i] * sigma
                rgb[v, u, i] = np.uint8(min(max(np.rint(c), np.float32(0.0)), np.float32(255.0)))


@numba.njit(cache=True, nogil=True)
def _count_target(R, o, rays, width, box, f, leaves):
    """How many pixels' nearest surface is the target (only its box's can be)."""
    u0, u1 = box[0, 0], box[0, 1]
    dirs = np.empty((width, 3))
    t_row, k_row = np.empty(width), np.empty(width, np.int64)
    n = 0
    for v in range(box[0, 2], box[0, 3] + 1):
        _nearest_row(R, o, rays, width, v, u0, u1, box, f, leaves, dirs, t_row, k_row)
        for u in range(u0, u1 + 1):
            n += k_row[u] == 0
    return n


def _camera(
    scene: dict[str, Any], pose: NDArray[np.float64], width: int, height: int, fov: tuple
) -> tuple[Any, ...]:
    """What the compiled passes take: rotation, origin, rays, each primitive's pixel box
    and the packed scene."""
    f, leaves = _pack(scene)
    rays = pixel_rays(width, height, *fov)
    R, o = np.ascontiguousarray(pose[:3, :3]), tuple(pose[:3, 3].tolist())
    fx, fy = focal_lengths((width, height), fov)
    return R, o, rays, width, _boxes(R, o, f, leaves, fx, fy, width, height), f, leaves


def target_share(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    width: int,
    height: int,
    fov_deg: tuple[float, float],
) -> float:
    """Ground-truth p of a camera at ``pose``: the share of its pixels whose nearest
    surface is the target (no shading, no noise; equal to the label image's share)."""
    n = _count_target(*_camera(scene, pose, width, height, fov_deg))
    return float(n) / (width * height)


def render(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    width: int,
    height: int,
    fov_deg: tuple[float, float],
    rng: np.random.Generator | None = None,
) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """RGB, labels and depth of ``scene`` seen by a camera at ``pose`` (4x4, world)."""
    img = np.empty((height, width, 3), np.uint8)
    labels = np.empty((height, width), np.uint8)
    depth = np.empty((height, width), np.float32)
    sigma = np.float32(scene.get("image_noise", 0))
    if rng is not None and sigma > 0:
        bank, choice = _noise_bank((height, width, 3)), noise_choice(rng)
    else:
        bank, choice, sigma = _NO_NOISE, (0, 0, 0), np.float32(0)
    R, o, rays, _, box, f, leaves = _camera(scene, pose, width, height, fov_deg)
    _cast(R, o, rays, box, f, leaves, bank, choice, sigma, img, labels, depth)
    return img, labels, depth
