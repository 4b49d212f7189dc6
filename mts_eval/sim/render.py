"""A deterministic CPU ray caster for scenes of analytic primitives (numpy only).

Per camera it returns RGB (uint8), a ground-truth label image (LABEL_* values) and depth
(float32 metres along the optical axis). Cameras are pinholes with +z forward, x right,
y down; shading is Lambertian with ambient light and a specular highlight on the pepper,
plus optional Gaussian pixel noise seeded by the caller.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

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


@lru_cache(maxsize=8)
def pixel_rays(width: int, height: int, fov_x: float, fov_y: float) -> NDArray[np.float64]:
    """3 x (H*W) ray directions in the camera frame, z = 1."""
    fx, fy = focal_lengths((width, height), (fov_x, fov_y))
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([(u - width / 2) / fx, (v - height / 2) / fy, np.ones_like(u)])
    return rays.reshape(3, -1)


def _ellipsoid(o, d, c, radii):
    oc = (o - c)[:, None] / radii[:, None]
    dd = d / radii[:, None]
    a = np.einsum("ij,ij->j", dd, dd)
    b = 2 * np.einsum("ij,i->j", dd, oc[:, 0])
    cc = float(oc[:, 0] @ oc[:, 0]) - 1
    disc = b * b - 4 * a * cc
    t = np.full(d.shape[1], np.inf)
    ok = disc >= 0
    t[ok] = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    t[t <= 0] = np.inf
    return t


def _disc(o, d, occ):
    n, e1, e2 = leaf_frame(occ)
    c = np.asarray(occ["centre"], float)
    denom = n @ d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c - o) @ n) / denom
    p = o[:, None] + d * t
    rel = p - c[:, None]
    a, b = occ["axes"]
    inside = ((e1 @ rel) / a) ** 2 + ((e2 @ rel) / b) ** 2 <= 1
    return np.where(inside & (t > 0) & np.isfinite(t), t, np.inf)


def _cylinder(o, d, stem):
    base = np.asarray(stem["base"], float)
    ox, oy = o[0] - base[0], o[1] - base[1]
    a = d[0] ** 2 + d[1] ** 2
    b = 2 * (ox * d[0] + oy * d[1])
    cc = ox * ox + oy * oy - stem["radius"] ** 2
    disc = b * b - 4 * a * cc
    t = np.full(d.shape[1], np.inf)
    ok = (disc >= 0) & (a > 0)
    t[ok] = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    z = o[2] + t * d[2] - base[2]
    t[(t <= 0) | (z < 0) | (z > stem["length"])] = np.inf
    return t


NOISE_BANK = 8


@lru_cache(maxsize=4)
def _noise_bank(shape: tuple[int, ...]) -> NDArray[np.float32]:
    """A fixed bank of standard-normal frames (seed 0), so noise costs one addition."""
    return np.random.default_rng(0).standard_normal((NOISE_BANK, *shape), dtype=np.float32)


def noise_frame(rng: np.random.Generator, shape: tuple[int, ...]) -> NDArray[np.float32]:
    """Unit Gaussian pixel noise: a bank frame chosen and flipped by ``rng``."""
    k, fy, fx = rng.integers(NOISE_BANK), rng.integers(2), rng.integers(2)
    frame = _noise_bank(tuple(shape))[k]
    return frame[:: 1 - 2 * fy, :: 1 - 2 * fx]


def _culled(hit, o, d, unit, centre, radius, *args):
    """``hit`` evaluated only on rays that pass within ``radius`` of ``centre``."""
    to_c = centre - o
    dist = float(np.linalg.norm(to_c))
    t = np.full(d.shape[1], np.inf)
    if dist <= radius:
        return hit(o, d, *args)
    cos_max = math.sqrt(1 - (radius / dist) ** 2)
    idx = np.flatnonzero(to_c @ unit >= cos_max * dist)
    if idx.size:
        t[idx] = hit(o, d[:, idx], *args)
    return t


def _trace(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    width: int,
    height: int,
    fov_deg: tuple[float, float],
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[Any], NDArray[np.float64], Any]:
    """Rays (world frame, z = 1 in the camera), the camera origin, the primitives' hits
    (the target first), and per ray the nearest depth and the index of the nearest hit
    (``len(hits)`` = the background)."""
    R, o = pose[:3, :3], pose[:3, 3]
    rays_c = pixel_rays(width, height, *fov_deg)
    d = R @ rays_c  # not normalised: t is then depth along the optical axis
    unit = d / np.linalg.norm(d, axis=0)
    tgt, stem = scene["target"], scene["stem"]
    centre = np.asarray(tgt["centre"])
    stem_mid = np.asarray(stem["base"]) + np.array([0.0, 0.0, stem["length"] / 2])
    hits = [
        (
            _culled(
                _ellipsoid, o, d, unit, centre, max(tgt["radii"]), centre, np.asarray(tgt["radii"])
            ),
            LABEL_TARGET,
            tgt,
        ),
        (
            _culled(_cylinder, o, d, unit, stem_mid, stem["length"] / 2 + stem["radius"], stem),
            LABEL_STEM,
            stem,
        ),
    ]
    hits += [
        (
            _culled(_disc, o, d, unit, np.asarray(occ["centre"]), max(occ["axes"]), occ),
            LABEL_OCCLUDER,
            occ,
        )
        for occ in scene["occluders"]
    ]
    bg = scene["background"]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_bg = np.where(d[0] > 0, (bg["x"] - o[0]) / d[0], np.inf)
    depth, nearest = t_bg.copy(), np.full(d.shape[1], len(hits), np.int8)
    for k, (t, _, _) in enumerate(hits):
        closer = t < depth
        depth[closer] = t[closer]
        nearest[closer] = k
    return d, o, hits, depth, nearest


def target_share(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    width: int,
    height: int,
    fov_deg: tuple[float, float],
) -> float:
    """Ground-truth p of a camera at ``pose``: the share of its pixels whose nearest
    surface is the target (no shading, no noise; equal to the label image's share)."""
    *_, nearest = _trace(scene, pose, width, height, fov_deg)
    return float(np.count_nonzero(nearest == 0)) / (width * height)  # hit 0: the target


def render(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    width: int,
    height: int,
    fov_deg: tuple[float, float],
    rng: np.random.Generator | None = None,
) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """RGB, labels and depth of ``scene`` seen by a camera at ``pose`` (4x4, world)."""
    d, o, hits, depth, nearest = _trace(scene, pose, width, height, fov_deg)
    bg = scene["background"]
    labels = np.full(d.shape[1], LABEL_BACKGROUND, np.uint8)
    rgb = np.zeros((d.shape[1], 3))
    light = np.asarray(scene["light"], float)
    light /= np.linalg.norm(light)
    amb = scene["ambient"]
    for k, (_, label, prim) in enumerate(hits):
        m = nearest == k
        if not m.any():
            continue
        labels[m] = label
        p = o[:, None] + d[:, m] * depth[m]
        normal = _normal(label, prim, p)
        view = -d[:, m] / np.linalg.norm(d[:, m], axis=0)
        if label == LABEL_OCCLUDER:
            normal = normal * np.sign(np.sum(normal * view, axis=0))  # both leaf sides lit
        lam = np.clip(light @ normal, 0, 1)
        col = np.asarray(prim["colour"])[:, None] * (amb + (1 - amb) * lam)
        if label == LABEL_TARGET:
            half = light[:, None] + view
            half /= np.linalg.norm(half, axis=0)
            col = col + 0.35 * np.clip(np.sum(half * normal, axis=0), 0, 1) ** 40
        rgb[m] = col.T
    sky = ~np.isfinite(depth)  # rays that miss everything: no depth, background colour
    depth[sky] = 0.0
    mbg = (nearest == len(hits)) & ~sky
    rgb[sky] = scene["background"]["colour2"]
    if mbg.any():
        p = (o[:, None] + d[:, mbg] * depth[mbg]).astype(np.float32)
        w = 0.5 + 0.5 * np.sin(p[1] * 53.0) * np.sin(p[2] * 41.0 + p[1] * 11.0)
        c1, c2 = np.asarray(bg["colour"], np.float32), np.asarray(bg["colour2"], np.float32)
        rgb[mbg] = c2 + w[:, None] * (c1 - c2)
    img = rgb.reshape(height, width, 3).astype(np.float32) * np.float32(255.0)
    if rng is not None and scene.get("image_noise", 0) > 0:
        img += noise_frame(rng, img.shape) * np.float32(scene["image_noise"])
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return out, labels.reshape(height, width), depth.reshape(height, width).astype(np.float32)


def _normal(label: int, prim: dict[str, Any], p: NDArray[np.float64]) -> NDArray[np.float64]:
    if label == LABEL_TARGET:
        n = (p - np.asarray(prim["centre"])[:, None]) / (np.asarray(prim["radii"])[:, None] ** 2)
    elif label == LABEL_STEM:
        n = p - np.asarray(prim["base"])[:, None]
        n[2] = 0
    else:
        n = np.repeat(leaf_frame(prim)[0][:, None], p.shape[1], axis=1)
    return n / np.linalg.norm(n, axis=0)
