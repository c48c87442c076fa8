"""Local illumination for the image-order modes: gradients of the trilinear field and
Blinn–Phong with a headlight.

Gradient (spacing-aware central differences of the *trilinear* field, one voxel apart
per axis, ``docs/theory.md`` §2 for the sampling):

    g_a(p) = (s(p + sp_a·e_a) − s(p − sp_a·e_a)) / (2·sp_a),   a = x, y, z

Blinn–Phong with a headlight (light at the eye, so the light vector l, the view vector
v = −d and the half vector h = normalize(l + v) all equal −d) and two-sided normals
(a volume's gradient has no preferred orientation):

    diffuse  = |n·l|,   specular = |n·h|^shininess,   n = g/|g|

    shade(colour) = colour·(k_a + k_d·diffuse) + k_s·specular·(white light)

Where |g| is below ``GRAD_EPS`` per world unit (a homogeneous region, no normal) the
sample is lit as if it faced the light: ``k_a + k_d`` and no specular highlight.

The Dr.Jit functions take ``m``, a type set of ``dvr.march.types()``; the NumPy
[`voxel_gradients`][dvr.modes.shading.voxel_gradients] serves the object-order modes and the default ``g_max``.

Example: with k_a = 0.3, k_d = 0.7, k_s = 0.3, shininess 32 and a normal at 60° to the
light, n·l = 0.5: diffuse term 0.3 + 0.35 = 0.65, specular 0.3·0.5³² ≈ 7e-11.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..errors import bad
from ..march import (Material, MarchSettings, device_floats, device_grid, device_rays,
                     pack_table, rgba_numpy, sample_s, types)
from ..model import Rays, TransferFunction, Volume
from ..render import RenderOp, cameras_list, resolve_settings, split_views

#: gradient magnitude (per world unit) below which a sample has no normal
GRAD_EPS = 1e-6


@dataclass(frozen=True)
class Shading:
    """Blinn–Phong coefficients (all ≥ 0): ambient k_a, diffuse k_d, specular k_s and the
    specular exponent. ``gradient_opacity`` p ≥ 0 (0: off) and ``gradient_max`` g_max > 0
    (per world unit; None: the largest central-difference gradient magnitude over the
    voxels, [`max_gradient`][dvr.modes.shading.max_gradient]) scale the material by ``min(|g|/g_max, 1)^p``
    (Kniss et al. 2002, gradient-magnitude-modulated opacity)."""

    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.3
    shininess: float = 32.0
    gradient_opacity: float = 0.0
    gradient_max: float | None = None

    def __post_init__(self):
        for name in ("ambient", "diffuse", "specular", "gradient_opacity"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Real) and np.isfinite(v) and v >= 0):
                raise bad("Shading", name, v, "a finite number >= 0")
        if not (isinstance(self.shininess, numbers.Real) and np.isfinite(self.shininess)
                and self.shininess >= 1):
            raise bad("Shading", "shininess", self.shininess, "a finite exponent >= 1")
        if self.gradient_max is not None and not (isinstance(self.gradient_max, numbers.Real)
                                                  and np.isfinite(self.gradient_max)
                                                  and self.gradient_max > 0):
            raise bad("Shading", "gradient_max", self.gradient_max,
                      "None (the volume's largest gradient) or a number > 0 per world unit")
        object.__setattr__(self, "ambient", float(self.ambient))
        object.__setattr__(self, "diffuse", float(self.diffuse))
        object.__setattr__(self, "specular", float(self.specular))
        object.__setattr__(self, "shininess", float(self.shininess))
        object.__setattr__(self, "gradient_opacity", float(self.gradient_opacity))


# ---------------------------------------------------------------------------------------
# Dr.Jit
# ---------------------------------------------------------------------------------------
def gradient(m, grid, p, st: MarchSettings, active):
    """Central-difference gradient of the trilinear field at ``p`` (Array3f, per world
    unit), one voxel spacing either side per axis."""
    comps = []
    for a in range(3):
        h = st.spacing[a]
        e = [0.0, 0.0, 0.0]
        e[a] = h
        off = m.Array3f(*e)
        comps.append((sample_s(m, grid, p + off, st, active)
                      - sample_s(m, grid, p - off, st, active)) * (0.5 / h))
    return m.Array3f(*comps)


def blinn_phong(m, g, d, sh: Shading):
    """Headlight Blinn–Phong factors ``(A, B)`` for gradients ``g`` and ray directions
    ``d`` (unit): shaded colour = colour·A + B·white (module docstring)."""
    gn = dr.norm(g)
    lit = gn > GRAD_EPS
    ndl = dr.abs(dr.dot(g, d)) / dr.select(lit, gn, 1.0)
    ndl = dr.minimum(ndl, 1.0)
    A = dr.select(lit, sh.ambient + sh.diffuse * ndl, sh.ambient + sh.diffuse)
    B = dr.select(lit, sh.specular * dr.power(ndl, sh.shininess), 0.0)
    return A, B


def gradient_modulation(m, g, sh: Shading, g_max: float):
    """``min(|g|/g_max, 1)^p`` (1 when p = 0)."""
    if sh.gradient_opacity == 0:
        return m.Float(1.0)
    r = dr.minimum(dr.norm(g) * (1.0 / g_max), 1.0)
    return dr.power(r, sh.gradient_opacity)


# ---------------------------------------------------------------------------------------
# NumPy
# ---------------------------------------------------------------------------------------
def voxel_gradients(s_grid: np.ndarray, spacing) -> np.ndarray:
    """Central differences of the s grid at the voxel centres, ``(nz, ny, nx, 3)`` in
    x, y, z order, per world unit (one-sided, halved, at the edges: the trilinear
    field's clamp-to-edge makes ``s(p ± sp)`` the edge value there)."""
    s = np.asarray(s_grid, dtype=np.float64)
    out = np.zeros(s.shape + (3,))
    for a, ax in ((0, 2), (1, 1), (2, 0)):  # x is the last array axis
        n = s.shape[ax]
        if n == 1:
            continue
        hi = np.take(s, np.minimum(np.arange(n) + 1, n - 1), axis=ax)
        lo = np.take(s, np.maximum(np.arange(n) - 1, 0), axis=ax)
        out[..., a] = (hi - lo) / (2.0 * spacing[a])
    return out


def max_gradient(s_grid: np.ndarray, spacing) -> float:
    """Largest voxel gradient magnitude (per world unit); 1 for a constant grid."""
    g = np.linalg.norm(voxel_gradients(s_grid, spacing), axis=-1).max()
    return float(g) if g > 0 else 1.0


# ---------------------------------------------------------------------------------------
# emission–absorption with local illumination (the ``ea_shaded`` mode)
# ---------------------------------------------------------------------------------------
# Per step i (the EA marcher's steps and midpoint samples, docs/theory.md §5), with
# A_i, B_i the Blinn–Phong factors and M_i = min(|g_i|/g_max, 1)^p:
#
#     q̃_i = M_i·(A_i·q(s_i) + B_i·κ(s_i)·(1, 1, 1)),   κ̃_i = M_i·κ(s_i)
#
# and the step composites (q̃_i, κ̃_i) exactly like EA. The specular term is white light
# reflected in proportion to the material's density κ (Levoy 1988: c·(k_a + k_d n·l) +
# k_s (n·h)^n); M scales the whole material (κ and q), so that homogeneous regions fade
# instead of glowing with emission they no longer absorb. A, B, M depend on the grid only,
# so q̃ and κ̃ are linear in the TF knot values: the replayed adjoint is the EA one with
#     ∂L/∂q_i = M_i·A_i·∂L/∂q̃_i,   ∂L/∂κ_i = M_i·(∂L/∂κ̃_i + B_i·Σ_c ∂L/∂q̃_i,c).

class ShadedMaterial(Material):
    """The material of shaded EA (comment above): per sample the Blinn–Phong factors A, B
    and the modulation M from the grid's gradient at the sample point."""

    def __init__(self, grid, st: MarchSettings, shading: "Shading", g_max: float):
        self.grid, self.st, self.sh, self.g_max = grid, st, shading, float(g_max)

    def prepare(self, m, path, smp, active):
        g = gradient(m, self.grid, smp.p, self.st, active)
        A, B = blinn_phong(m, g, path.ray.d, self.sh)
        return A, B, gradient_modulation(m, g, self.sh, self.g_max)

    def effective(self, m, ctx, q, kappa):
        A, B, M = ctx
        return (q * A + B * kappa) * M, kappa * M

    def pullback(self, m, ctx, g_q, g_k):
        A, B, M = ctx
        return g_q * (M * A), M * (g_k + B * (g_q.x + g_q.y + g_q.z))


def render_shaded_rays(volume: Volume, emission, absorption, rays: Rays, settings=None,
                       sh: "Shading | None" = None, g_max: float | None = None):
    """Differentiable (forward and reverse, w.r.t. ``emission`` Float 3R and
    ``absorption`` Float R) RGBA per ray (Array4f) of shaded EA. The s grid is not
    differentiated (the normals depend on it non-linearly). ``g_max`` defaults to
    ``sh.gradient_max`` or [`max_gradient`][dvr.modes.shading.max_gradient] of the volume."""
    s = resolve_settings("render_shaded_rays", settings)
    sh = Shading() if sh is None else sh
    m = types(s.double)
    q, k = device_floats(m, emission), device_floats(m, absorption)
    st = MarchSettings.of(volume, dr.width(k), s)
    if g_max is None:
        g_max = sh.gradient_max
    if g_max is None:
        g_max = max_gradient(volume.normalized(), volume.spacing)
    grid = device_grid(volume, m)
    return dr.custom(RenderOp, grid, pack_table(m, q, k), device_rays(rays, m), st, False,
                     ShadedMaterial(grid, st, sh, g_max))


def render_shaded(volume: Volume, tf: TransferFunction, cameras, settings=None,
                  **options) -> list:
    """Images (list of float32 ``(H, W, 4)``) of EA with Blinn–Phong-shaded emission;
    ``options`` are [`Shading`][dvr.modes.shading.Shading] fields and ``RenderSettings`` overrides."""
    cams, _ = cameras_list("render_shaded", cameras)
    sh_kw = {k: options.pop(k) for k in list(options) if k in Shading.__dataclass_fields__}
    s = resolve_settings("render_shaded", settings, **options)
    rays = Rays.for_settings(cams, volume, s)
    with dr.suspend_grad():
        out = render_shaded_rays(volume, tf.emission, tf.absorption, rays, s, Shading(**sh_kw))
    return split_views(rgba_numpy(out), cams)
