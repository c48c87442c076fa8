"""The Dr.Jit renderer as a differentiable JAX function.

``dr.wrap`` only lets Dr.Jit call JAX, so the other direction is built here from
``jax.pure_callback``:

- [`jax_render_vjp`][dvr.jax.jax_render_vjp] — ``jax.custom_vjp``: the primal callback renders, the backward
  callback runs the replayed adjoint (``RenderOp.backward``). For gradient-based solvers
  (BFGS, Adam): one forward + one adjoint pass per gradient.
- [`jax_render_jvp`][dvr.jax.jax_render_jvp] — ``jax.custom_jvp``: the tangent callback takes a *batch* of
  tangents (``vmap_method="expand_dims"``), so ``jax.jacfwd`` (what optimistix least
  squares uses with ``jac="fwd"``) reaches Dr.Jit once. A batch of one runs Dr.Jit's
  forward mode; a larger batch computes every pixel's derivative with respect to every
  knot in one replay (``dvr.march.passes.jacobian``: each sample touches two knots) and
  contracts it with the tangents.

Both map ``(emission (R, 3), absorption (R,)) -> images (N, 4)`` RGBA for the fixed rays
of a [`DrjitRenderer`][dvr.jax.DrjitRenderer] (all views concatenated, row-major per view, or the subset
``keep`` of them). Everything is float32; the volume and cameras are fixed.

[`image_function`][dvr.jax.image_function] wraps either as a function returning one image per camera,
``(V, H, W, 4)``. Example (a loss of the images and its gradient with respect to the
knots)::

    f = image_function(volume, cameras, tf.knots, settings)
    loss = lambda q, k: jnp.mean((f(q, k) - target) ** 2)
    g_q, g_k = jax.jit(jax.grad(loss, argnums=(0, 1)))(tf.emission, tf.absorption)
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import drjit as dr
import jax
import jax.numpy as jnp
import numpy as np

from .errors import bad
from .march import (JACOBIAN_COLUMNS, MarchSettings, VolumeRays, device_grid, device_rays, jacobian,
                    pack_table, primal, rgba_numpy, types)
from .model import Rays, RenderSettings, Volume, check_knots
from .render import compose_rgba, render_rays, resolve_settings


@dataclass
class CallCounts:
    """Renderer passes: primal renders, replayed adjoints, forward-mode (JVP) passes and
    Jacobian replays, each over all rays."""

    forward: int = 0
    adjoint: int = 0
    jvp: int = 0
    jacobian: int = 0

    def as_dict(self) -> dict:
        return {"forward": self.forward, "adjoint": self.adjoint, "jvp": self.jvp,
                "jacobian": self.jacobian}


@dataclass
class DrjitRenderer:
    """Fixed volume, cameras and settings; renders any TF with R knots.

    ``keep``: optional boolean mask (or index array) of the cameras' rays to render (in
    camera order), e.g. only those that hit the volume box; ``rays``: the cameras' rays
    when the caller has them already (``Rays.from_cameras`` with the settings' jitter
    seed). Shapes: emission (R, 3),
    absorption (R,), images (N, 4) with N the number of rays kept (default: every
    pixel of every view). Everything is float32 (``settings.double`` must be False)."""

    volume: Volume
    cameras: list
    knots: int
    settings: RenderSettings | None = None
    keep: np.ndarray | None = None
    rays: Rays | None = None
    counts: CallCounts = field(default_factory=CallCounts)

    def __post_init__(self):
        self.knots = check_knots("DrjitRenderer", "knots", self.knots)
        self.settings = resolve_settings("DrjitRenderer", self.settings)
        if self.settings.double:
            raise bad("DrjitRenderer", "settings.double", True, "False (the bridge is float32)")
        self.m = types()
        rays = self.rays
        if rays is None:
            rays = Rays.for_settings(self.cameras, self.volume, self.settings)
        self.rays = rays if self.keep is None else rays.subset(self.keep, self.volume)
        self.n = self.rays.count
        self._cache = None

    # -- helpers ----------------------------------------------------------------------
    def _check(self, emission, absorption):
        q = np.asarray(emission, dtype=np.float32)
        k = np.asarray(absorption, dtype=np.float32)
        if q.shape != (self.knots, 3) or k.shape != (self.knots,):
            raise bad("DrjitRenderer", "emission/absorption", (q.shape, k.shape),
                      f"shapes ({self.knots}, 3) and ({self.knots},)")
        return q, k

    def _graph(self, q, k):
        """Render with gradients tracked; cache the graph for an adjoint that follows."""
        key = hashlib.sha1(q.tobytes() + k.tobytes()).hexdigest()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1:]
        qf, kf = self.m.Float(q.ravel()), self.m.Float(k)
        dr.enable_grad(qf, kf)
        out = self._render(qf, kf)
        dr.eval(out)
        self.counts.forward += 1
        self._cache = (key, qf, kf, out)
        return qf, kf, out

    def _render(self, qf, kf):
        return render_rays(self.volume, qf, kf, self.rays, self.settings)

    # -- passes -----------------------------------------------------------------------
    def render(self, emission, absorption) -> np.ndarray:
        """Images (N, 4) for the TF."""
        q, k = self._check(emission, absorption)
        with dr.suspend_grad():
            out = self._render(self.m.Float(q.ravel()), self.m.Float(k))
        self.counts.forward += 1
        return rgba_numpy(out)

    def render_for_vjp(self, emission, absorption) -> np.ndarray:
        """Images (N, 4), keeping the AD graph so that the next [`vjp`][dvr.jax.DrjitRenderer.vjp] at the same TF
        runs the adjoint alone (one forward + one adjoint per gradient)."""
        q, k = self._check(emission, absorption)
        return rgba_numpy(self._graph(q, k)[2])

    def vjp(self, emission, absorption, cotangent) -> tuple[np.ndarray, np.ndarray]:
        """``(∂⟨ct, img⟩/∂q (R, 3), ∂⟨ct, img⟩/∂κ (R,))`` by the replayed adjoint."""
        q, k = self._check(emission, absorption)
        ct = np.asarray(cotangent, dtype=np.float32).reshape(self.n, 4)
        qf, kf, out = self._graph(q, k)
        self._cache = None  # the traversal consumes the graph
        loss = dr.sum(dr.sum(out * self.m.Array4f(*ct.T)))
        dr.backward(loss)
        self.counts.adjoint += 1
        return qf.grad.numpy().reshape(self.knots, 3), kf.grad.numpy()

    def jvp(self, emission, absorption, t_emission, t_absorption) -> np.ndarray:
        """Directional derivative (N, 4) along (t_q (R, 3), t_κ (R,)) by forward mode."""
        q, k = self._check(emission, absorption)
        tq, tk = self._check(t_emission, t_absorption)
        qf, kf = self.m.Float(q.ravel()), self.m.Float(k)
        dr.enable_grad(qf, kf)
        out = self._render(qf, kf)
        dr.set_grad(qf, self.m.Float(tq.ravel()))
        dr.set_grad(kf, self.m.Float(tk))
        dr.forward_to(out)
        self.counts.forward += 1
        self.counts.jvp += 1
        return rgba_numpy(dr.grad(out))

    def jacobian(self, emission, absorption) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Images and their Jacobian in compact form from one forward + one replay.

        Returns ``img (N, 4)``, ``Jq (N, R)`` with ∂RGB_c/∂q_{k,c} = Jq[n, k] for each
        channel c (∂A/∂q = 0), and ``Jk (N, R, 4)`` = ∂out_c/∂κ_k."""
        q, k = self._check(emission, absorption)
        m = self.m
        st = MarchSettings.of(self.volume, self.knots, self.settings)
        with dr.suspend_grad():
            table = pack_table(m, m.Float(q.ravel()), m.Float(k))
            path = VolumeRays(m, device_grid(self.volume, m), device_rays(self.rays, m), st)
            C, T = primal(m, path, table, self.knots)
            dr.eval(C, T)
            jac = dr.zeros(m.Float, self.n * self.knots * JACOBIAN_COLUMNS)
            jacobian(m, path, table, self.knots, st.background, (C, T), jac,
                     dr.arange(m.UInt32, self.n))
            img = rgba_numpy(compose_rgba(m, C, T, st.background))
            J = jac.numpy().reshape(self.n, self.knots, JACOBIAN_COLUMNS)
        self.counts.forward += 1
        self.counts.jacobian += 1
        return img, J[:, :, 0], J[:, :, 1:]

    def jvp_batch(self, emission, absorption, t_emission, t_absorption) -> np.ndarray:
        """Directional derivatives (B, N, 4) for B tangents (B, R, 3), (B, R).

        B ≤ 2 runs forward mode per tangent; larger batches contract the Jacobian."""
        tq = np.asarray(t_emission, dtype=np.float32).reshape(-1, self.knots, 3)
        tk = np.asarray(t_absorption, dtype=np.float32).reshape(-1, self.knots)
        if tq.shape[0] <= 2:
            return np.stack([self.jvp(emission, absorption, a, b) for a, b in zip(tq, tk)])
        _, Jq, Jk = self.jacobian(emission, absorption)
        out = np.einsum("nkc,bk->bnc", Jk, tk, optimize=True)
        out[:, :, :3] += np.einsum("nk,bkc->bnc", Jq, tq, optimize=True)
        return out


def _shape(r: DrjitRenderer):
    return jax.ShapeDtypeStruct((r.n, 4), jnp.float32)


def jax_render_vjp(renderer: DrjitRenderer):
    """``f(emission, absorption) -> images (N, 4)``, reverse-differentiable in JAX."""

    @jax.custom_vjp
    def f(q, k):
        return jax.pure_callback(renderer.render, _shape(renderer), q, k)

    def fwd(q, k):
        return jax.pure_callback(renderer.render_for_vjp, _shape(renderer), q, k), (q, k)

    def bwd(res, ct):
        q, k = res
        spec = (jax.ShapeDtypeStruct(q.shape, jnp.float32), jax.ShapeDtypeStruct(k.shape, jnp.float32))
        dq, dk = jax.pure_callback(renderer.vjp, spec, q, k, ct)
        return dq.astype(q.dtype), dk.astype(k.dtype)

    f.defvjp(fwd, bwd)
    return f


def jax_render_jvp(renderer: DrjitRenderer):
    """``f(emission, absorption) -> images (N, 4)``, forward-differentiable in JAX
    (``jax.jvp``, ``jax.jacfwd``, optimistix least squares with ``jac="fwd"``)."""

    @jax.custom_jvp
    def f(q, k):
        return jax.pure_callback(renderer.render, _shape(renderer), q, k)

    def cb(q, k, tq, tk):
        lead = tq.shape[:-2]
        out = renderer.jvp_batch(q.reshape(q.shape[-2:]), k.reshape(k.shape[-1:]), tq, tk)
        return out.reshape(lead + (renderer.n, 4)).astype(np.float32)

    @f.defjvp
    def f_jvp(primals, tangents):
        q, k = primals
        tq, tk = tangents
        y = f(q, k)
        dy = jax.pure_callback(cb, _shape(renderer), q, k, tq, tk, vmap_method="expand_dims")
        return y, dy

    return f


def image_function(volume: Volume, cameras, knots: int, settings: RenderSettings | None = None,
                   *, mode: str = "reverse"):
    """``f(emission (R, 3), absorption (R,)) -> images (V, H, W, 4)``, one per camera (all
    of one size), differentiable in JAX: ``mode="reverse"`` (``jax.grad``, ``jax.vjp``,
    through [`jax_render_vjp`][dvr.jax.jax_render_vjp]) or ``"forward"`` (``jax.jvp``, ``jax.jacfwd``,
    through [`jax_render_jvp`][dvr.jax.jax_render_jvp]). It composes with ``jax.jit``; the renderer runs in
    Dr.Jit (float32) through ``jax.pure_callback``."""
    if mode not in ("reverse", "forward"):
        raise bad("image_function", "mode", mode, "'reverse' (jax.grad) or 'forward' (jax.jvp)")
    cams = list(cameras)
    if len({(c.width, c.height_px) for c in cams}) != 1:
        raise bad("image_function", "cameras", [(c.width, c.height_px) for c in cams],
                  "cameras of one image size")
    r = DrjitRenderer(volume, cams, knots, settings)
    f = jax_render_vjp(r) if mode == "reverse" else jax_render_jvp(r)
    shape = (len(cams), cams[0].height_px, cams[0].width, 4)

    def images(emission, absorption):
        return f(emission, absorption).reshape(shape)

    images.renderer = r
    return images
