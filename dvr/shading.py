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

The functions come in two forms: Dr.Jit (``m`` a namespace of ``dvr.render.types()``)
for the marchers and NumPy (``*_np``) for the object-order modes and tests.

Example: with k_a = 0.3, k_d = 0.7, k_s = 0.3, shininess 32 and a normal at 60° to the
light, n·l = 0.5: diffuse term 0.3 + 0.35 = 0.65, specular 0.3·0.5³² ≈ 7e-11.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .errors import bad
from .march import MarchSettings, gather_trilinear, trilinear_setup

#: gradient magnitude (per world unit) below which a sample has no normal
GRAD_EPS = 1e-6


@dataclass(frozen=True)
class Shading:
    """Blinn–Phong coefficients (all ≥ 0): ambient k_a, diffuse k_d, specular k_s and the
    specular exponent. ``gradient_opacity`` p ≥ 0 (0: off) and ``gradient_max`` g_max > 0
    (per world unit; None: the largest central-difference gradient magnitude over the
    voxels, :func:`max_gradient`) scale the material by ``min(|g|/g_max, 1)^p``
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
def sample(m, grid, p, st: MarchSettings, active):
    """Trilinear s at world points ``p`` (Array3f)."""
    idx, wts = trilinear_setup(m, p, st)
    return gather_trilinear(m, grid, idx, wts, active)


def gradient(m, grid, p, st: MarchSettings, active):
    """Central-difference gradient of the trilinear field at ``p`` (Array3f, per world
    unit), one voxel spacing either side per axis."""
    comps = []
    for a in range(3):
        h = st.spacing[a]
        e = [0.0, 0.0, 0.0]
        e[a] = h
        off = m.Array3f(*e)
        comps.append((sample(m, grid, p + off, st, active)
                      - sample(m, grid, p - off, st, active)) * (0.5 / h))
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


def blinn_phong_np(g: np.ndarray, d: np.ndarray, sh: Shading) -> tuple[np.ndarray, np.ndarray]:
    """NumPy twin of :func:`blinn_phong`: ``g``, ``d`` arrays (..., 3)."""
    gn = np.linalg.norm(g, axis=-1)
    lit = gn > GRAD_EPS
    ndl = np.minimum(np.abs(np.sum(g * d, axis=-1)) / np.where(lit, gn, 1.0), 1.0)
    A = np.where(lit, sh.ambient + sh.diffuse * ndl, sh.ambient + sh.diffuse)
    B = np.where(lit, sh.specular * ndl ** sh.shininess, 0.0)
    return A, B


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

def _shaded_sample(m, grid, table, ray, i, st, sh, g_max, active):
    from .march import step_geometry, tf_lookup

    b1, delta, p = step_geometry(m, ray, i, st)
    s = sample(m, grid, p, st, active)
    k, f, val, _ = tf_lookup(m, table, s, st, active)
    g = gradient(m, grid, p, st, active)
    A, B = blinn_phong(m, g, ray.d, sh)
    M = gradient_modulation(m, g, sh, g_max)
    return b1, delta, k, f, val, A, B, M


def march_shaded(m, mode, grid, table, ray, st: MarchSettings, sh: Shading, g_max: float, *,
                 final=None, grad_out=None, grad_table=None, tangent_table=None):
    """The EA marcher with shaded emission; modes as :func:`dvr.march.march` (gradients
    with respect to the table only)."""
    from .march import phi_series

    hit = ray.t_far > ray.t_start
    i = m.UInt32(0)
    T = m.Float(1.0)
    C = m.Array3f(0.0)

    def effective(val, A, B, M):
        q = m.Array3f(val.x, val.y, val.z)
        return (q * A + B * val.w) * M, val.w * M

    if mode == "primal":
        def body(i, C, T, active):
            b1, delta, _, _, val, A, B, M = _shaded_sample(m, grid, table, ray, i, st, sh,
                                                            g_max, active)
            qe, ke = effective(val, A, B, M)
            phi, _ = phi_series(m, ke * delta)
            C = dr.select(active, dr.fma(qe, T * delta * phi, C), C)
            T = dr.select(active, T * dr.exp(-ke * delta), T)
            i = i + 1
            return i, C, T, active & (b1 < ray.t_far)

        _, C, T, _ = dr.while_loop(state=(i, C, T, m.Bool(hit)), cond=lambda *s: s[-1],
                                   body=body, label="dvr_shaded")
        return C, T

    if mode == "backward":
        C_final, T_end = final
        dC, dT = grad_out
        dTT = dT * T_end

        def body(i, Cacc, T, active):
            b1, delta, k, f, val, A, B, M = _shaded_sample(m, grid, table, ray, i, st, sh,
                                                            g_max, active)
            qe, ke = effective(val, A, B, M)
            x = ke * delta
            phi, dphi = phi_series(m, x)
            w = delta * phi
            dw = delta * delta * dphi
            Cacc = Cacc + qe * (T * w)
            g_qe = dC * (T * w)
            g_ke = dr.dot(dC, qe) * (T * dw) - delta * (dr.dot(dC, C_final - Cacc) + dTT)
            g_q = g_qe * (M * A)
            g_k = M * (g_ke + B * (g_qe.x + g_qe.y + g_qe.z))
            g4 = m.Array4f(g_q.x, g_q.y, g_q.z, g_k)
            dr.scatter_add(grad_table, g4 * (1.0 - f), k, active)
            dr.scatter_add(grad_table, g4 * f, k + 1, active)
            T = dr.select(active, T * dr.exp(-x), T)
            i = i + 1
            return i, Cacc, T, active & (b1 < ray.t_far)

        dr.while_loop(state=(i, C, T, m.Bool(hit)), cond=lambda *s: s[-1], body=body,
                      label="dvr_shaded_adjoint")
        return None

    if mode == "forward":
        def body(i, C, T, dCt, dlogT, active):
            b1, delta, k, f, val, A, B, M = _shaded_sample(m, grid, table, ray, i, st, sh,
                                                            g_max, active)
            lo = dr.gather(m.Array4f, tangent_table, k, active)
            hi = dr.gather(m.Array4f, tangent_table, k + 1, active)
            dval = dr.fma(f, hi - lo, lo)
            qe, ke = effective(val, A, B, M)
            dqe, dke = effective(dval, A, B, M)
            x = ke * delta
            phi, dphi = phi_series(m, x)
            w = delta * phi
            dw = delta * delta * dphi
            dCt = dr.select(active, dCt + T * (qe * (dlogT * w + dw * dke) + dqe * w), dCt)
            C = dr.select(active, dr.fma(qe, T * w, C), C)
            dlogT = dr.select(active, dlogT - delta * dke, dlogT)
            T = dr.select(active, T * dr.exp(-x), T)
            i = i + 1
            return i, C, T, dCt, dlogT, active & (b1 < ray.t_far)

        out = dr.while_loop(state=(i, C, T, m.Array3f(0.0), m.Float(0.0), m.Bool(hit)),
                            cond=lambda *s: s[-1], body=body, label="dvr_shaded_forward")
        return out[3], out[4]

    raise ValueError(f"march_shaded(): parameter 'mode' got {mode!r}; "
                     "valid: 'primal', 'backward', 'forward'")


class ShadedRenderOp(dr.CustomOp):
    """Shaded EA: primal march, replayed adjoint and tangent march w.r.t. the TF table."""

    def eval(self, table, grid, ray, st, sh, g_max):
        from .render import compose_rgba, types

        self.m = m = types(st.double)
        self.table, self.grid, self.ray, self.st, self.sh, self.g_max = \
            table, grid, ray, st, sh, g_max
        C, T = march_shaded(m, "primal", grid, table, ray, st, sh, g_max)
        dr.eval(C, T)
        self.C, self.T = C, T
        return compose_rgba(m, C, T, st.background)

    def backward(self):
        from .render import split_grad_out

        m = self.m
        grad_table = dr.zeros(m.Float, dr.width(self.table))
        march_shaded(m, "backward", self.grid, self.table, self.ray, self.st, self.sh,
                     self.g_max, final=(self.C, self.T),
                     grad_out=split_grad_out(m, self.grad_out(), self.st.background),
                     grad_table=grad_table)
        self.set_grad_in("table", grad_table)

    def forward(self):
        m = self.m
        tt = self.grad_in("table")
        if dr.width(tt) != dr.width(self.table):
            tt = dr.zeros(m.Float, dr.width(self.table))
        dC, dlogT = march_shaded(m, "forward", self.grid, self.table, self.ray, self.st,
                                 self.sh, self.g_max, tangent_table=tt)
        bg = self.st.background
        dT = self.T * dlogT
        self.set_grad_out(m.Array4f(dC.x + dT * bg[0], dC.y + dT * bg[1], dC.z + dT * bg[2], -dT))

    def name(self):
        return "dvr_shaded"


def render_shaded_rays(grid, emission, absorption, rays, st: MarchSettings,
                       sh: Shading = Shading(), g_max: float | None = None):
    """Differentiable (forward and reverse, w.r.t. ``emission`` Float 3R and
    ``absorption`` Float R) RGBA per ray (Array4f) of shaded EA. ``grid`` (Float, the s
    grid) is not differentiated (the normals depend on it non-linearly). ``g_max``
    defaults to ``sh.gradient_max`` or :func:`max_gradient` of the grid."""
    from .render import pack_table, types

    m = types(st.double)
    if g_max is None:
        g_max = sh.gradient_max
    if g_max is None:
        nx, ny, nz = st.shape_xyz
        g_max = max_gradient(dr.detach(grid).numpy().reshape(nz, ny, nx), st.spacing)
    table = pack_table(m, emission, absorption)
    return dr.custom(ShadedRenderOp, table, dr.detach(grid), rays.drjit(m), st, sh, float(g_max))
