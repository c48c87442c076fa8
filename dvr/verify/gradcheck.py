"""Agreement between the Dr.Jit renderer and the JAX reference, as a table.

Checks (each a row: quantity, oracle, mean/max relative error, cosine, pass/fail):

1. images: Dr.Jit vs JAX float32 (and vs JAX float64), max |a − b| ≤ ``image_tol`` ×
   max radiance, or twice the float32 reference's own distance from float64 where that
   is larger (sample positions in float32 world coordinates carry ~6e-8·|x| of rounding,
   which on sharp uint8 data moves s by ~1e-5 and the image by a few 1e-5);
2. reverse gradients of ``L = Σ W ⊙ image`` (W fixed random weights) w.r.t. q, κ and the
   voxels: Dr.Jit replay adjoint vs ``jax.grad`` (float32), relative error
   ``|a − b| / max(|b|, ε)`` with ε = 1e-3·max|b| (mean and max), and the cosine of the
   whole vectors (≥ ``cosine_min``);
   Both renderers also run in float64, where they must agree to 1e-7 (images and every
   gradient entry; typically 1e-13, more only where a sample lies within rounding of a TF
   knot): that is the check of the semantics, free of float32 rounding.
3. forward mode: Dr.Jit ``dr.forward`` vs ``jax.jvp`` along random directions;
4. the reference itself: ``jax.grad`` in float64 vs float64 central differences on a few
   knots (five-point stencil, ``h = eps^(1/5)·max(1, |x|)``, truncation ~h⁴) and voxels
   (two-point, ``h = eps^(1/3)·max(1, |x|)``, narrow enough not to straddle a TF kink).
   The two-point ``h = √eps`` leaves a rounding error of ~1e-8·|L|/|g|, which exceeds
   1e-6 for the small entries of a loss summed over many pixels. Where samples sit exactly on
   TF knots (a kink of κ(s)), ``fd_scheme="forward"`` uses one-sided differences
   (s + h stays in the segment that the segment rule picks, theory §3 and §6).

``gradcheck(volume, tf, cameras, ...)`` returns the rows; ``dvr gradcheck SCENE`` prints
them and exits with status 1 when a row fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import jax
import jax.numpy as jnp
import numpy as np

from ..march import rgba_numpy, types
from ..model import Rays, RenderSettings
from ..render import render_rays
from . import reference


@dataclass
class Row:
    quantity: str
    oracle: str
    mean_rel: float
    max_rel: float
    cosine: float
    threshold: str
    passed: bool

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Tolerances:
    """Pass thresholds (float32 unless stated)."""

    image: float = 5e-6        # max |Dr.Jit − JAX| / max radiance (the issue asks 1e-5)
    grad_mean: float = 1e-4    # mean relative error of gradients
    grad_max: float = 1e-2     # max relative error (entries ≥ 1e-3·max only)
    cosine: float = 0.99999    # cosine similarity of gradient vectors
    jvp: float = 1e-4          # relative error of directional derivatives
    fd64: float = 1e-6         # float64 jax.grad vs finite differences (knots), max relative
    fd64_voxels: float = 5e-6  # the same for voxels: two-point stencil, rounding ~eps·L/(h·g)
    f64: float = 1e-7          # Dr.Jit float64 vs JAX float64, images and gradients


def _rel(a, b, floor=1e-3):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    scale = np.abs(b).max() if b.size else 0.0
    if scale == 0:
        return 0.0, float(np.abs(a).max(initial=0.0)), 1.0 if not np.any(a) else 0.0
    err = np.abs(a - b) / np.maximum(np.abs(b), floor * scale)
    cos = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))
    return float(err.mean()), float(err.max()), cos


class _Problem:
    """One scene evaluated by both renderers, with the same rays and loss weights."""

    def __init__(self, volume, tf, cameras, settings: RenderSettings, seed):
        self.volume, self.tf, self.cameras = volume, tf, list(cameras)
        self.settings = settings
        self.rays = Rays.for_settings(self.cameras, volume, settings)
        self.W = np.random.default_rng(seed).random((self.rays.count, 4)).astype(np.float32)
        self.step_length = volume.step_length(settings.step)
        self.kw = dict(spacing=volume.spacing, origin=volume.origin, box=volume.box,
                       samples=settings.samples,
                       step_length=self.step_length, background=settings.background,
                       jitter=self.rays.xi if settings.jitter_seed is not None else None,
                       early_termination=settings.early_termination)
        self.s = volume.normalized()
        self.q = tf.emission.astype(np.float32)
        self.k = tf.absorption.astype(np.float32)

    # Dr.Jit ---------------------------------------------------------------------------
    def drjit(self, tangents=None, double=False):
        m = types(double)
        g, q, k = m.Float(self.s.ravel()), m.Float(self.q.ravel()), m.Float(self.k)
        dr.enable_grad(g, q, k)
        out = render_rays(self.volume, q, k, self.rays, self.settings.with_(double=double),
                          grid=g)
        L = dr.sum(dr.sum(out * m.Array4f(*self.W.T)))
        img = rgba_numpy(out)
        if tangents is not None:
            tg, tq, tk = tangents
            dr.set_grad(g, m.Float(tg.ravel()))
            dr.set_grad(q, m.Float(tq.ravel()))
            dr.set_grad(k, m.Float(tk))
            dr.forward_to(L)
            return img, float(dr.grad(L)[0])
        dr.backward(L)
        return img, (g.grad.numpy().reshape(self.s.shape), q.grad.numpy().reshape(self.q.shape),
                     k.grad.numpy())

    # JAX ------------------------------------------------------------------------------
    def jax_loss(self, dtype=jnp.float32):
        o, d = self.rays.origins.astype(dtype), self.rays.directions.astype(dtype)
        W = jnp.asarray(self.W, dtype)

        def L(s, q, k):
            img = reference.render_rays(s, q, k, o, d, dtype=dtype, **self.kw)
            return jnp.sum(W * img), img
        return L


def gradcheck(volume, tf, cameras, settings: RenderSettings | None = None, *, seed=0,
              fd_entries=6, fd_scheme="central", tol: Tolerances | None = None,
              progress=None) -> list[Row]:
    """Run checks 1–4 on one scene (``settings``: a [`dvr.RenderSettings`][dvr.model.settings.RenderSettings], default
    its defaults; ``double`` is set per check); returns the table rows."""
    tol = tol or Tolerances()
    say = progress or (lambda msg: None)
    settings = (settings or RenderSettings()).with_(double=False)
    P = _Problem(volume, tf, cameras, settings, seed)
    rows = []

    say("rendering with Dr.Jit and JAX (float32), and JAX float64")
    img_dr, (gg, gq, gk) = P.drjit()
    L32 = P.jax_loss(jnp.float32)
    (val, img_jx), grads = jax.value_and_grad(L32, argnums=(0, 1, 2), has_aux=True)(
        jnp.asarray(P.s), jnp.asarray(P.q), jnp.asarray(P.k))
    img_jx = np.asarray(img_jx)
    with jax.enable_x64(True):
        L64 = P.jax_loss(jnp.float64)
        s64, q64, k64 = (jnp.asarray(x, jnp.float64) for x in (P.s, tf.emission, tf.absorption))
        (_, img64), g64 = jax.value_and_grad(L64, argnums=(0, 1, 2), has_aux=True)(s64, q64, k64)
        img64, g64 = np.asarray(img64), [np.asarray(x) for x in g64]
    P.q, P.k = tf.emission, tf.absorption  # the float64 Dr.Jit pass gets float64 knots
    img_dr64, (gg64, gq64, gk64) = P.drjit(double=True)
    P.q, P.k = tf.emission.astype(np.float32), tf.absorption.astype(np.float32)
    peak = max(float(np.abs(img64[:, :3]).max()), 1e-30)
    # The float32 floor: how far the float32 reference itself is from float64. Two float32
    # implementations cannot be expected to agree better than about twice that.
    floor32 = float(np.abs(img_jx - img64).max()) / peak
    thr = max(tol.image, 2 * floor32)
    diff = float(np.abs(img_dr - img_jx).max()) / peak
    rows.append(Row("image RGBA", "JAX float32", float(np.abs(img_dr - img_jx).mean()) / peak, diff,
                    1.0, f"max <= {thr:.2g} x max radiance (floor32 {floor32:.1e})", diff <= thr))
    # Against float64 truth, float32 compositing of n steps may lose ~n·eps32 (a product of
    # n transmittance factors), so the bound is max(image tol, 2·n_max·eps32).
    n_max = int(np.ceil(P.rays.segment_lengths.max() / P.step_length)) + 1
    thr64 = max(tol.image, 2 * n_max * float(np.finfo(np.float32).eps))
    d64 = float(np.abs(img_dr - img64).max()) / peak
    rows.append(Row("image RGBA", "JAX float64", float(np.abs(img_dr - img64).mean()) / peak, d64,
                    1.0, f"max <= {thr64:.2g} x max radiance (2 n eps32, n = {n_max})", d64 <= thr64))

    # Both implementations in float64: the same quadrature must agree to rounding.
    e_img = float(np.abs(img_dr64 - img64).max()) / peak
    rows.append(Row("image RGBA (float64)", "JAX float64", e_img, e_img, 1.0, f"max <= {tol.f64:g}",
                    e_img <= tol.f64))
    for name, a, c in (("grad q (float64)", gq64, g64[1]), ("grad kappa (float64)", gk64, g64[2]),
                       ("grad voxels (float64)", gg64, g64[0])):
        mean, mx, cos = _rel(a, c)
        rows.append(Row(name, "jax.grad float64", mean, mx, cos, f"max <= {tol.f64:g}", mx <= tol.f64))

    for name, a, b, c in (("grad q", gq, grads[1], g64[1]), ("grad kappa", gk, grads[2], g64[2]),
                          ("grad voxels", gg, grads[0], g64[0])):
        mean, mx, cos = _rel(a, b)
        fm, fx, fc = _rel(np.asarray(b), c)  # float32 reference vs float64: its own floor
        t_mean, t_max = max(tol.grad_mean, 2 * fm), max(tol.grad_max, 2 * fx)
        t_cos = min(tol.cosine, 1 - 2 * (1 - fc))
        ok = mean <= t_mean and mx <= t_max and cos >= t_cos
        rows.append(Row(name, "jax.grad float32", mean, mx, cos,
                        f"mean <= {t_mean:.2g}, max <= {t_max:.2g}, cos >= {t_cos:.7f}", ok))

    say("forward mode vs jax.jvp")
    rng = np.random.default_rng(seed + 1)
    rels, dots = [], []
    for _ in range(3):
        t = (rng.standard_normal(P.s.shape).astype(np.float32),
             rng.standard_normal(P.q.shape).astype(np.float32),
             rng.standard_normal(P.k.shape).astype(np.float32))
        _, jd = P.drjit(tangents=t)
        _, (jj, _) = jax.jvp(L32, (jnp.asarray(P.s), jnp.asarray(P.q), jnp.asarray(P.k)),
                             tuple(jnp.asarray(x) for x in t))
        scale = (np.abs(gg).ravel() @ np.abs(t[0]).ravel() + np.abs(gq).ravel() @ np.abs(t[1]).ravel()
                 + np.abs(gk) @ np.abs(t[2]))
        rels.append(abs(jd - float(jj)) / max(scale, 1e-30))
        dots.append((jd, float(jj)))
    a, b = np.array(dots).T
    mx = float(max(rels))
    rows.append(Row("JVP (3 random directions)", "jax.jvp float32", float(np.mean(rels)), mx,
                    _rel(a, b)[2], f"max <= {tol.jvp:g}", mx <= tol.jvp))

    say("float64 jax.grad vs central differences")
    with jax.enable_x64(True):
        f = jax.jit(lambda s, q, k: L64(s, q, k)[0])
        eps64 = float(np.finfo(np.float64).eps)
        # central differences: the five-point stencil (error O(h⁴), h ~ eps^(1/5)) for the
        # knots, on which the image depends smoothly; the two-point one with
        # h ~ eps^(1/3) for voxels, whose κ(s(v)) has kinks that a wide stencil straddles.
        # forward: one-sided, h = √eps (for samples exactly on a TF knot).
        pick = np.random.default_rng(seed + 2)
        for name, which, g in (("q", 1, g64[1]), ("kappa", 2, g64[2]), ("voxels", 0, g64[0])):
            base = [s64, q64, k64][which]
            g = np.asarray(g).ravel()
            order = np.argsort(-np.abs(g))
            idx = np.concatenate([order[:fd_entries // 2],
                                  pick.choice(g.size, fd_entries - fd_entries // 2, replace=False)])

            def at(i, h):
                args = [s64, q64, k64]
                e = jnp.zeros(base.size, jnp.float64).at[i].set(h).reshape(base.shape)
                args[which] = base + e
                return float(f(*args))
            fd = []
            for i in idx:
                # Step scale: the entry's own size, floored at 1e-2 of the largest entry
                # (an absolute h ~ 1e-3 on κ ~ 0.1/mm over a 300 mm ray would make h·L
                # large enough for the stencil's truncation error to show).
                x = max(abs(float(base.ravel()[i])), 1e-2 * float(jnp.abs(base).max()), 1e-12)
                if fd_scheme == "forward":
                    h = eps64 ** 0.5 * x
                    fd.append((at(i, h) - at(i, 0.0)) / h)
                elif which == 0:
                    h = eps64 ** (1 / 3) * x
                    fd.append((at(i, h) - at(i, -h)) / (2 * h))
                else:
                    h = eps64 ** 0.2 * x
                    fd.append((-at(i, 2 * h) + 8 * at(i, h) - 8 * at(i, -h) + at(i, -2 * h)) / (12 * h))
            mean, mx, cos = _rel(g[idx], np.array(fd), floor=1e-2)
            tol_fd = tol.fd64_voxels if which == 0 else tol.fd64
            if fd_scheme == "forward":
                tol_fd *= 10
            rows.append(Row(f"grad {name} ({len(idx)} entries)", f"float64 {fd_scheme} differences",
                            mean, mx, cos, f"max <= {tol_fd:g}", mx <= tol_fd))
    return rows


def format_table(rows: list[Row]) -> str:
    head = f"{'quantity':28s} {'oracle':28s} {'mean rel':>10s} {'max rel':>10s} {'cosine':>10s}  result"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.quantity:28s} {r.oracle:28s} {r.mean_rel:10.2e} {r.max_rel:10.2e} "
                     f"{r.cosine:10.7f}  {'pass' if r.passed else 'FAIL'}  ({r.threshold})")
    return "\n".join(lines)
