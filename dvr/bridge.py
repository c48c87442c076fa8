"""The Dr.Jit renderer as a differentiable JAX function.

``dr.wrap`` only lets Dr.Jit call JAX, so the other direction is built here from
``jax.pure_callback``:

- :func:`jax_render_vjp` — ``jax.custom_vjp``: the primal callback renders, the backward
  callback runs the replayed adjoint (``RenderOp.backward``). For gradient-based solvers
  (BFGS, Adam): one forward + one adjoint pass per gradient.
- :func:`jax_render_jvp` — ``jax.custom_jvp``: the tangent callback takes a *batch* of
  tangents (``vmap_method="expand_dims"``), so ``jax.jacfwd`` (what optimistix least
  squares uses with ``jac="fwd"``) reaches Dr.Jit once. A batch of one runs Dr.Jit's
  forward mode; a larger batch computes every pixel's derivative with respect to every
  knot in one replay (``march(mode="jacobian")``: each sample touches two knots) and
  contracts it with the tangents.

Both map ``(emission (R, 3), absorption (R,)) -> images (N, 4)`` RGBA for the fixed rays
of a :class:`DrjitRenderer` (all views concatenated, row-major per view). Everything is
float32; the volume and cameras are fixed.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import drjit as dr
import jax
import jax.numpy as jnp
import numpy as np

from .errors import bad
from .march import march
from .render import Rays, make_settings, pack_table, render_rays, types
from .volume import Volume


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

    Shapes: emission (R, 3), absorption (R,), images (N, 4) with N the total pixel count."""

    volume: Volume
    cameras: list
    knots: int
    step: float = 0.5
    background: tuple = (0.0, 0.0, 0.0)
    jitter_seed: int | None = None
    early_termination: float | None = None
    counts: CallCounts = field(default_factory=CallCounts)

    def __post_init__(self):
        self.m = types()
        self.rays = Rays.from_cameras(self.cameras, self.volume, self.jitter_seed)
        self.st = make_settings(self.volume, self.knots, self.step, self.background,
                                self.early_termination)
        self.grid = self.m.Float(self.volume.normalized().ravel())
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

    def _to_np(self, out) -> np.ndarray:
        return np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy(), out.w.numpy()], axis=1)

    def _graph(self, q, k):
        """Render with gradients tracked; cache the graph for an adjoint that follows."""
        key = hashlib.sha1(q.tobytes() + k.tobytes()).hexdigest()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1:]
        qf, kf = self.m.Float(q.ravel()), self.m.Float(k)
        dr.enable_grad(qf, kf)
        out = render_rays(self.grid, qf, kf, self.rays, self.st)
        dr.eval(out)
        self.counts.forward += 1
        self._cache = (key, qf, kf, out)
        return qf, kf, out

    # -- passes -----------------------------------------------------------------------
    def render(self, emission, absorption) -> np.ndarray:
        """Images (N, 4) for the TF."""
        q, k = self._check(emission, absorption)
        with dr.suspend_grad():
            out = render_rays(self.grid, self.m.Float(q.ravel()), self.m.Float(k), self.rays, self.st)
        self.counts.forward += 1
        return self._to_np(out)

    def render_for_vjp(self, emission, absorption) -> np.ndarray:
        """Images (N, 4), keeping the AD graph so that the next :meth:`vjp` at the same TF
        runs the adjoint alone (one forward + one adjoint per gradient)."""
        q, k = self._check(emission, absorption)
        return self._to_np(self._graph(q, k)[2])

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
        out = render_rays(self.grid, qf, kf, self.rays, self.st)
        dr.set_grad(qf, self.m.Float(tq.ravel()))
        dr.set_grad(kf, self.m.Float(tk))
        dr.forward_to(out)
        self.counts.forward += 1
        self.counts.jvp += 1
        return self._to_np(dr.grad(out))

    def jacobian(self, emission, absorption) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Images and their Jacobian in compact form from one forward + one replay.

        Returns ``img (N, 4)``, ``Jq (N, R)`` with ∂RGB_c/∂q_{k,c} = Jq[n, k] for each
        channel c (∂A/∂q = 0), and ``Jk (N, R, 4)`` = ∂out_c/∂κ_k."""
        q, k = self._check(emission, absorption)
        m = self.m
        with dr.suspend_grad():
            qf, kf = m.Float(q.ravel()), m.Float(k)
            table = pack_table(m, qf, kf)
            ray = self.rays.drjit(m)
            C, T = march(m, "primal", self.grid, table, ray, self.st)
            dr.eval(C, T)
            jac = dr.zeros(m.Float, self.n * self.knots * 5)
            march(m, "jacobian", self.grid, table, ray, self.st, final=(C, T),
                  grad_out=dr.arange(m.UInt32, self.n), grad_table=jac)
            dr.eval(jac)
        self.counts.forward += 1
        self.counts.jacobian += 1
        bg = np.asarray(self.st.background, dtype=np.float32)
        Tn = T.numpy()
        img = np.concatenate([np.stack([C.x.numpy(), C.y.numpy(), C.z.numpy()], 1) + Tn[:, None] * bg,
                              (1 - Tn)[:, None]], axis=1)
        J = jac.numpy().reshape(self.n, self.knots, 5)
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
