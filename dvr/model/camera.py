"""Pinhole and orthographic cameras, generated views and ray generation.

``docs/theory.md`` section 4. ``forward = normalize(target − eye)``,
``right = normalize(forward × up)``, ``up' = right × forward``; pixel (c, r) of a W×H
image maps to ``x = (2(c+½)/W − 1)·h·W/H``, ``y = (1 − 2(r+½)/H)·h`` with
``h = tan(fov/2)`` (pinhole) or ``height/2`` (orthographic). Row 0 is the top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import bad, finite_array
from .memory import BYTES_PER_RAY, check_memory
from .volume import WORLD_LIMIT


def _vec3(func, name, v):
    a = finite_array(func, name, v, ndim=1)
    if a.shape != (3,):
        raise bad(func, name, v, "three numbers (x, y, z)")
    return a


@dataclass(frozen=True)
class Camera:
    """A view: ``projection`` is ``"pinhole"`` (``fov`` degrees, vertical) or
    ``"orthographic"`` (``height`` world units, the vertical extent of the view)."""

    eye: tuple
    target: tuple
    up: tuple = (0.0, 0.0, 1.0)
    width: int = 256
    height_px: int = 256
    projection: str = "pinhole"
    fov: float = 30.0
    height: float = 1.0

    def __post_init__(self):
        f = "Camera"
        eye, tgt, up = _vec3(f, "eye", self.eye), _vec3(f, "target", self.target), _vec3(f, "up", self.up)
        for name, v in (("eye", eye), ("target", tgt)):
            if np.any(np.abs(v) > WORLD_LIMIT):
                raise bad(f, name, getattr(self, name), f"coordinates within ±{WORLD_LIMIT:g} world units")
        if np.linalg.norm(tgt - eye) == 0:
            raise bad(f, "target", self.target, "a point different from eye")
        fwd = (tgt - eye) / np.linalg.norm(tgt - eye)
        if np.linalg.norm(np.cross(fwd, up)) < 1e-9 * max(np.linalg.norm(up), 1e-300):
            raise bad(f, "up", self.up, "a direction not parallel to target − eye")
        for name in ("width", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise bad(f, name, v, "an integer number of pixels >= 1")
        if self.projection not in ("pinhole", "orthographic"):
            raise bad(f, "projection", self.projection, "'pinhole' or 'orthographic'")
        if self.projection == "pinhole" and not (0 < self.fov < 180):
            raise bad(f, "fov", self.fov, "a vertical field of view in degrees, 0 < fov < 180")
        if self.projection == "orthographic" and not (np.isfinite(self.height) and self.height > 0):
            raise bad(f, "height", self.height, "a view height > 0 in world units")
        object.__setattr__(self, "eye", tuple(map(float, eye)))
        object.__setattr__(self, "target", tuple(map(float, tgt)))
        object.__setattr__(self, "up", tuple(map(float, up)))

    @property
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(forward, right, up')`` unit vectors."""
        eye, tgt, up = (np.asarray(v) for v in (self.eye, self.target, self.up))
        fwd = (tgt - eye) / np.linalg.norm(tgt - eye)
        right = np.cross(fwd, up)
        right /= np.linalg.norm(right)
        return fwd, right, np.cross(right, fwd)

    @property
    def pixels(self) -> int:
        return self.width * self.height_px

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions, float64 ``(H·W, 3)``, row-major."""
        W, H = self.width, self.height_px
        fwd, right, upv = self.frame
        h = np.tan(np.radians(self.fov) / 2) if self.projection == "pinhole" else self.height / 2
        c = np.arange(W) + 0.5
        r = np.arange(H) + 0.5
        x = (2 * c / W - 1) * h * W / H
        y = (1 - 2 * r / H) * h
        X, Y = np.meshgrid(x, y)  # (H, W)
        X, Y = X.ravel()[:, None], Y.ravel()[:, None]
        eye = np.asarray(self.eye)
        if self.projection == "pinhole":
            d = fwd + X * right + Y * upv
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            o = np.broadcast_to(eye, d.shape).copy()
        else:
            o = eye + X * right + Y * upv
            d = np.broadcast_to(fwd, o.shape).copy()
        return o, d

    def with_size(self, width: int, height_px: int) -> "Camera":
        from dataclasses import replace

        return replace(self, width=int(width), height_px=int(height_px))


#: bytes a view takes besides its rays (the Camera and its vectors), rounded up
BYTES_PER_VIEW = 1024


def check_view_count(func: str, param: str, n, width: int = 256, height_px: int = 256) -> int:
    """``n`` as an int >= 1 whose views of ``width`` × ``height_px`` and their rays fit in
    the memory available now (``dvr.model.rays.check_memory``), checked before any view is
    made; the message says to use fewer views. (Where one view alone does not fit, the
    image size is at fault: that is left to the renderer's check, which names it.)"""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise bad(func, param, n, "an integer number of views >= 1")
    n = int(n)
    one = BYTES_PER_VIEW + int(width) * int(height_px) * BYTES_PER_RAY
    try:  # one view that does not fit is the image size's fault: the renderer names it
        check_memory(one, func, param, "")
    except ValueError:
        return n
    check_memory(n * one, func, param,
                 f"{n:,} views of {int(width)} x {int(height_px)}",
                 f"use fewer views ({param}) or smaller ones")
    return n


def _check_distance(func: str, distance) -> None:
    if not (isinstance(distance, (int, float, np.integer, np.floating)) and 0 < distance <= WORLD_LIMIT):
        raise bad(func, "distance", distance, f"a distance > 0 and <= {WORLD_LIMIT:g} world units")


def orbit(n: int, target, distance: float, *, elevation: float = 20.0, azimuth: float = 0.0,
          **camera_kw) -> list[Camera]:
    """``n`` views on a circle at ``elevation`` degrees, azimuths ``azimuth + 360°·i/n``."""
    n = check_view_count("orbit", "n", n, camera_kw.get("width", 256), camera_kw.get("height_px", 256))
    _check_distance("orbit", distance)
    if not distance > 0:
        raise bad("orbit", "distance", distance, "a distance > 0")
    t = np.asarray(target, dtype=np.float64)
    e = np.radians(elevation)
    cams = []
    for i in range(int(n)):
        a = np.radians(azimuth) + 2 * np.pi * i / n
        eye = t + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        cams.append(Camera(tuple(eye), tuple(t), (0.0, 0.0, 1.0), **camera_kw))
    return cams


def fibonacci_sphere(n: int, target, distance: float, **camera_kw) -> list[Camera]:
    """``n`` views on a Fibonacci sphere: ``z_i = 1 − (2i+1)/n``, ``φ_i = i·π(3 − √5)``."""
    n = check_view_count("fibonacci_sphere", "n", n, camera_kw.get("width", 256),
                         camera_kw.get("height_px", 256))
    _check_distance("fibonacci_sphere", distance)
    if not distance > 0:
        raise bad("fibonacci_sphere", "distance", distance, "a distance > 0")
    t = np.asarray(target, dtype=np.float64)
    cams = []
    for i in range(int(n)):
        z = 1 - (2 * i + 1) / n
        rho = np.sqrt(max(0.0, 1 - z * z))
        phi = i * np.pi * (3 - np.sqrt(5))
        eye = t + distance * np.array([rho * np.cos(phi), rho * np.sin(phi), z])
        up = (0.0, 1.0, 0.0) if abs(z) > 0.99 else (0.0, 0.0, 1.0)
        cams.append(Camera(tuple(eye), tuple(t), up, **camera_kw))
    return cams


def intersect_box(origins, directions, box_min, box_max) -> tuple[np.ndarray, np.ndarray]:
    """Slab-method ray/box intersection (NumPy float64): ``(t_near, t_far)`` per ray.

    A zero direction component gives an unbounded interval when the origin lies inside
    that slab and an empty one otherwise.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (np.asarray(box_min) - o) * inv
        t1 = (np.asarray(box_max) - o) * inv
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    inside = (o >= box_min) & (o <= box_max)
    lo = np.where(d == 0, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(d == 0, np.where(inside, np.inf, -np.inf), hi)
    return lo.max(axis=1), hi.min(axis=1)
