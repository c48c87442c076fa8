"""Solvers for :class:`fit.problem.FitProblem`, driven one iteration at a time.

``fit(problem, solver=...)`` runs one of

- ``"lm"`` — optimistix ``LevenbergMarquardt`` (least squares, ``options={"jac": "fwd"}``)
  on the Dr.Jit renderer, linear solver ``lineax.Normal(lineax.Cholesky())``;
- ``"gn"`` — optimistix ``GaussNewton``, same residuals and linear solver;
- ``"bfgs"`` — optimistix ``BFGS`` minimising the same loss, gradients from the replayed
  adjoint through ``dvr.bridge.jax_render_vjp``;
- ``"adam"`` — the DiffDVR first-order baseline: Adam (lr 0.8, β = (0.9, 0.999)), 200
  iterations, loss = mean |image residual| (the same weighted residuals as LM) + 0.4 ×
  mean over knots and channels of (q̂_{k+1} − q̂_k)² (the RGB emission in the problem's
  units q̂ = q/q_scale, i.e. the softplus of the pre-activations Adam moves), random
  normal start in pre-activation space (from the seed), gradients through
  ``jax_render_vjp``; ``adam_smooth`` changes the 0.4;
- ``"lm_jax"`` — the same LM on the pure-JAX reference renderer
  (``dvr.reference.render_rays``), for the speed comparison.

Jacobians for LM/GN. The residual is a ``jax.custom_jvp`` whose tangent callback takes
the whole batch of tangents at once (``vmap_method="expand_dims"``, as in
``dvr.bridge.jax_render_jvp``), so optimistix's ``jac="fwd"`` reaches Dr.Jit once per
iterate. ``jacobian=``

- ``"compressed"`` (default): one Dr.Jit Jacobian replay per new iterate
  (``DrjitRenderer.jacobian``: every pixel's derivative with respect to every knot)
  gives G = [J r]ᵀ[J r] (block structure, float64, NumPy); with G = UᵀU the solver sees
  the P + 1 residuals ``U[:, P]`` and Jacobian ``U[:, :P]``, which have the same
  Gauss–Newton model and the same loss as the M ≈ 330 000 image residuals (see
  :class:`DrjitModel`), so LM/GN take the same steps with (2P+1)×P linear algebra;
- ``"full"``: the M image residuals; the callback returns rows of the full Jacobian
  (one replay per iterate, kept for the trust-region product);
- ``"bridge"``: ``jax_render_jvp`` unchanged (one forward-mode pass and one replay with a
  dense contraction per step).

The linear solver is ``lineax.Normal(lineax.Cholesky())`` throughout (measured fastest).

All three give the same iterates up to float32 round-off; docs/fitting.md has timings.

Only rays that hit the volume box are rendered in the fit (the others do not depend on
the TF); the loss adds their constant part.

Every iteration: loss, held-out PSNR (when the problem has held-out views), a checkpoint
(``fit.checkpoint``), the progress bar and an optional ``callback(info)``. Stopping:
the solver's rtol/atol test, ``max_steps`` (total iterations), ``time_budget`` (seconds
of this call), Ctrl-C (first: finish the iteration and stop; second: stop at once) or a
``KeyboardInterrupt`` raised by the callback — in every case the best iterate is kept.
"""

from __future__ import annotations

import hashlib
import math
import signal
import sys
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from dvr.bridge import DrjitRenderer, jax_render_jvp, jax_render_vjp
from dvr.errors import bad
from dvr.render import Rays
from dvr.transfer import TransferFunction

from .checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from .metrics import psnr
from .problem import FitProblem, sigmoid

__all__ = ["fit", "FitResult", "SOLVERS", "DEFAULTS", "DrjitModel", "HitRenderer"]

SOLVERS = ("lm", "gn", "bfgs", "adam", "lm_jax")

#: per-solver defaults: max_steps, rtol, atol
DEFAULTS = {
    "lm": dict(max_steps=150, rtol=1e-5, atol=1e-7),
    "gn": dict(max_steps=150, rtol=1e-5, atol=1e-7),
    "bfgs": dict(max_steps=1000, rtol=1e-6, atol=1e-9),
    "adam": dict(max_steps=200, rtol=0.0, atol=0.0),
    "lm_jax": dict(max_steps=150, rtol=1e-5, atol=1e-7),
}
#: LM damping relative to the mean curvature at the start: see :func:`lm_gain`
LM_TAU = 1e-8
ADAM_LR = 0.8
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
ADAM_SMOOTH = 0.4  # weight of the RGB smoothness prior (mean squared first difference of q̂)


# ---------------------------------------------------------------------------------------
# BLAS threads
# ---------------------------------------------------------------------------------------
def _openblas():
    """NumPy's bundled OpenBLAS (ctypes handle and symbol prefix), or None."""
    import ctypes
    import glob
    import os

    if "lib" in _OPENBLAS:
        return _OPENBLAS["lib"]
    lib = None
    d = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in sorted(glob.glob(os.path.join(d, "*openblas*.so*"))):
        try:
            h = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                          ("openblas_get_num_threads", "openblas_set_num_threads")):
            if hasattr(h, get) and hasattr(h, set_):
                lib = (getattr(h, get), getattr(h, set_))
                break
        if lib:
            break
    _OPENBLAS["lib"] = lib
    return lib


_OPENBLAS: dict = {}


@contextmanager
def blas_threads(n: int):
    """Run NumPy's OpenBLAS with ``n`` threads inside the block (best effort). On the
    2-core machines this project runs on, multi-threaded OpenBLAS next to Dr.Jit's and
    XLA's thread pools made the Jacobian products 5–40× slower and erratic; one thread
    is steady."""
    lib = _openblas()
    if lib is None:
        yield
        return
    get, set_ = lib
    old = int(get())
    set_(int(n))
    try:
        yield
    finally:
        set_(old)


# ---------------------------------------------------------------------------------------
# the Dr.Jit side
# ---------------------------------------------------------------------------------------
@dataclass
class HitRenderer(DrjitRenderer):
    """A :class:`dvr.bridge.DrjitRenderer` over a subset ``keep`` (bool mask) of the
    cameras' rays, in camera order."""

    keep: np.ndarray | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.keep is not None:
            r = self.rays
            k = np.asarray(self.keep, dtype=bool)
            self.rays = Rays(r.origins[k], r.directions[k], self.volume, r.xi[k])
            self.n = self.rays.count


def _renderer(problem: FitProblem, cameras=None, keep=None) -> HitRenderer:
    return HitRenderer(problem.volume, list(problem.cameras if cameras is None else cameras),
                       problem.knots, problem.step, tuple(problem.background),
                       problem.jitter_seed, problem.early_termination, keep=keep)


class DrjitModel:
    """Residuals of the free pre-activations ``y`` and their Jacobian, on Dr.Jit.

    ``mode="compressed"`` (default): the Gauss–Newton model of the M image residuals is
    carried by P + 1 numbers. With ``B = [J r]`` (J the M×P Jacobian, r the residuals)
    and ``G = BᵀB = UᵀU`` (Cholesky, float64, U upper triangular), the compressed
    residual is ``r_c = U[:, P]`` and its Jacobian ``J_c = U[:, :P]``: for every step δ,
    ``‖J_c δ + r_c‖ = ‖J δ + r‖`` and ``‖r_c‖ = ‖r‖`` (U = QᵀB for the thin QR B = QU),
    so LM/GN take exactly the steps of the full problem, their trust-region tests see
    the true loss, and the linear algebra is (P+1)×P instead of M×P. G is accumulated in
    NumPy from the compact Jacobian of one Dr.Jit replay using its block structure
    (∂RGB_c/∂q_{k,c'} = 0 for c ≠ c', ∂A/∂q = 0). Each evaluation at a new iterate is
    one Jacobian replay (with its own primal render).

    ``mode="full"``: ``residual(y)`` is the (M,) vector (one render) and the tangent
    callback returns rows of the full M×P Jacobian (one replay, kept for the iterate).
    """

    def __init__(self, problem: FitProblem, z_fixed, mode: str = "compressed"):
        if mode not in ("compressed", "full"):
            raise bad("DrjitModel", "mode", mode, "'compressed' or 'full'")
        self.p = problem
        self.mode = mode
        self.r = _renderer(problem, keep=problem.hit)
        self.z_fixed = np.asarray(z_fixed, dtype=np.float64)
        self.target = problem.res_target.astype(np.float32)
        self.w = problem.res_weight.astype(np.float32)
        self.P = problem.n_params
        self.M = int(self.target.size)
        self.F = np.nonzero(problem.free)[0]
        self.out_size = self.P + 1 if mode == "compressed" else self.M
        self._cache: dict = {}
        self._evaluated: set = set()
        self._buf = None
        self.ridge_used = 0
        self.skipped_jvp = 0

    def qk(self, y):
        z = self.p.y_to_z(np.asarray(y, dtype=np.float64).reshape(-1)[: self.P], self.z_fixed)
        q, k = self.p.z_to_qk(z)
        return z, q, k

    def _key(self, y):
        y = np.asarray(y, dtype=np.float32).reshape(-1)[: self.P]
        return y, hashlib.sha1(y.tobytes()).hexdigest()

    def _remember(self, key, value):
        # least recently used first; compressed entries are small ((P+1)×P), full ones
        # are M×P (hundreds of MB on the main problem)
        size = 32 if self.mode == "compressed" else 2
        while len(self._cache) >= size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = value
        return value

    def _lookup(self, key):
        if key in self._cache:
            v = self._cache.pop(key)
            self._cache[key] = v  # most recently used
            return v
        return None

    def _chain(self, z):
        zf = z[self.F]
        dq = self.p.q_scale * sigmoid(zf[:, :3])  # ∂q/∂z (nf, 3)
        dk = self.p.k_scale * sigmoid(zf[:, 3])  # ∂κ/∂z (nf,)
        return dq, dk

    # -- compressed ---------------------------------------------------------------------
    def _compressed(self, y):
        y, key = self._key(y)
        hit = self._lookup(key)
        if hit is not None:
            return hit
        z, q, k = self.qk(y)
        with blas_threads(1):
            img, Jq, Jk = self.r.jacobian(q, k)
            out = self._compress(z, img, Jq, Jk)
        return self._remember(key, out)

    def _compress(self, z, img, Jq, Jk):
        R, P = self.p.knots, self.P
        w = self.w.astype(np.float64)  # (n, 4)
        res = (img.astype(np.float64) - self.target) * w  # weighted residuals (n, 4)
        # per channel: weighted derivative tables, contiguous float64 (n, R), in buffers
        # kept between calls (fresh 300 MB allocations cost more in page faults than the
        # products themselves)
        n = Jq.shape[0]
        if self._buf is None or self._buf.shape != (7, n, R):
            self._buf = np.empty((7, n, R))
        Wq, Wk = self._buf[:3], self._buf[3:]
        for c in range(3):
            np.multiply(Jq, w[:, c:c + 1], out=Wq[c])
        for c in range(4):
            np.multiply(Jk[:, :, c], w[:, c:c + 1], out=Wk[c])
        same_rgb = bool(np.all(w[:, 0] == w[:, 1]) and np.all(w[:, 0] == w[:, 2]))
        Aqq0 = Wq[0].T @ Wq[0]
        Aqq = [Aqq0] * 3 if same_rgb else [Aqq0] + [Wq[c].T @ Wq[c] for c in (1, 2)]
        Akk = Wk.reshape(-1, R).T @ Wk.reshape(-1, R)
        Aqk = [Wq[c].T @ Wk[c] for c in range(3)]
        gq = [Wq[c].T @ res[:, c] for c in range(3)]
        gk = sum(Wk[c].T @ res[:, c] for c in range(4))
        # restrict to the free knots and apply the softplus chain rule
        F = self.F
        nf = F.size
        dq, dk = self._chain(z)
        G = np.zeros((P + 1, P + 1))
        ik = 4 * np.arange(nf) + 3
        sub = np.ix_(F, F)
        G[np.ix_(ik, ik)] = Akk[sub] * np.outer(dk, dk)
        G[ik, P] = G[P, ik] = gk[F] * dk
        for c in range(3):
            iq = 4 * np.arange(nf) + c
            G[np.ix_(iq, iq)] = Aqq[c][sub] * np.outer(dq[:, c], dq[:, c])
            B = Aqk[c][sub] * np.outer(dq[:, c], dk)
            G[np.ix_(iq, ik)] = B
            G[np.ix_(ik, iq)] = B.T
            G[iq, P] = G[P, iq] = gq[c][F] * dq[:, c]
        G[P, P] = float(np.sum(res * res))
        U = self._cholesky_upper(G)
        return U[:, P].astype(np.float32), np.ascontiguousarray(U[:, :P], dtype=np.float32)

    def _cholesky_upper(self, G):
        scale = float(np.max(np.abs(np.diag(G)))) or 1.0
        eps = 0.0
        for _ in range(8):
            try:
                L = np.linalg.cholesky(G + eps * scale * np.eye(G.shape[0]))
                if eps:
                    self.ridge_used += 1
                return L.T
            except np.linalg.LinAlgError:
                eps = 1e-14 if eps == 0 else eps * 100
        w_, V = np.linalg.eigh(G)  # last resort: any square root gives the same model
        return (np.sqrt(np.maximum(w_, 0))[:, None] * V.T)

    # -- full ---------------------------------------------------------------------------
    def residual_full(self, y) -> np.ndarray:
        _, q, k = self.qk(y)
        img = self.r.render(q, k)
        return ((img - self.target) * self.w).reshape(-1).astype(np.float32)

    def jacobian_T(self, y) -> np.ndarray:
        """Full Jacobian, transposed: float32 (P, M)."""
        y, key = self._key(y)
        hit = self._lookup(key)
        if hit is not None:
            return hit
        z, q, k = self.qk(y)
        with blas_threads(1):
            _, Jq, Jk = self.r.jacobian(q, k)
        dq, dk = (v.astype(np.float32) for v in self._chain(z))
        F, n = self.F, self.r.n
        JT = np.zeros((F.size, 4, n, 4), dtype=np.float32)
        JqF = np.ascontiguousarray(Jq[:, F].T)  # (nf, n)
        for c in range(3):
            JT[:, c, :, c] = JqF * dq[:, c:c + 1] * self.w[None, :, c]
        JT[:, 3] = np.transpose(Jk[:, F, :], (1, 0, 2)) * dk[:, None, None] * self.w[None]
        return self._remember(key, JT.reshape(self.P, self.M))

    # -- JAX ----------------------------------------------------------------------------
    def residual(self, y) -> np.ndarray:
        self._evaluated.add(self._key(y)[1])
        return self._compressed(y)[0] if self.mode == "compressed" else self.residual_full(y)

    def mark_evaluated(self, y) -> None:
        """Declare ``y`` a point whose residual the solver has seen (a restored state)."""
        self._evaluated.add(self._key(y)[1])

    def jax_function(self):
        """``y (P,) -> residuals (out_size,)``, forward-differentiable (custom_jvp)."""
        P, S = self.P, self.out_size
        shape = jax.ShapeDtypeStruct((S,), jnp.float32)
        eye = np.eye(P, dtype=np.float32)

        def primal_cb(y):
            return self.residual(y)

        def tangent_cb(y, ty):
            if np.asarray(y).size != P:
                raise ValueError(f"DrjitModel: a batched primal of shape {np.shape(y)} "
                                 "(only tangents may be batched)")
            ty = np.asarray(ty, dtype=np.float32)
            lead = ty.shape[:-1]
            t2 = ty.reshape(-1, P)
            if self._key(y)[1] not in self._evaluated:
                # a Jacobian at a point whose residual was never evaluated: only the
                # zero-filled f_info of optimistix's initial state (its trust-region
                # prediction is computed but not used on the first step). Skip the replay.
                self.skipped_jvp += 1
                return np.zeros(lead + (S,), np.float32)
            if self.mode == "compressed":
                out = t2 @ self._compressed(y)[1].T
            else:
                JT = self.jacobian_T(y)
                out = JT if (t2.shape[0] == P and np.array_equal(t2, eye)) else t2 @ JT
            return np.asarray(out, dtype=np.float32).reshape(lead + (S,))

        @jax.custom_jvp
        def f(y):
            return jax.pure_callback(primal_cb, shape, y)

        @f.defjvp
        def f_jvp(primals, tangents):
            (y,), (ty,) = primals, tangents
            return f(y), jax.pure_callback(tangent_cb, shape, y, ty, vmap_method="expand_dims")

        return f


# ---------------------------------------------------------------------------------------
# JAX pieces shared by the solvers
# ---------------------------------------------------------------------------------------
class _Params:
    """y (free pre-activations) -> (q, κ) in JAX."""

    def __init__(self, problem: FitProblem, z_fixed):
        self.p = problem
        self.z_fixed = jnp.asarray(z_fixed, jnp.float32)
        self.F = jnp.asarray(np.nonzero(problem.free)[0])

    def z(self, y):
        return self.z_fixed.at[self.F].set(y.reshape(-1, 4))

    def qk(self, y):
        z = self.z(y)
        return self.p.q_scale * jax.nn.softplus(z[:, :3]), self.p.k_scale * jax.nn.softplus(z[:, 3])

    def prior_residual(self, y):
        """sqrt(λ·M/(R − 1))·(Δq̂, Δκ̂): so that ½‖·‖²/M is the prior term of L."""
        p = self.p
        z = self.z(y)
        d = jnp.concatenate([jnp.diff(jax.nn.softplus(z[:, :3]), axis=0).ravel(),
                             jnp.diff(jax.nn.softplus(z[:, 3]))])
        return math.sqrt(p.smoothness * p.n_residuals / (p.knots - 1)) * d


def _residual_fn(problem: FitProblem, z_fixed, solver: str, jacobian: str, gain: float = 1.0,
                 model=None):
    """(fn(y, args) -> (residuals, None), renderer-or-None, model-or-None)."""
    par = _Params(problem, z_fixed)
    if solver == "lm_jax":
        from dvr import reference

        rays = problem.rays
        h = problem.hit
        grid = jnp.asarray(problem.volume.normalized())
        o = jnp.asarray(rays.origins[h], jnp.float32)
        d = jnp.asarray(rays.directions[h], jnp.float32)
        xi = None if problem.jitter_seed is None else jnp.asarray(rays.xi[h])
        vol = problem.volume
        tgt = jnp.asarray(problem.res_target)
        w = jnp.asarray(problem.res_weight)

        def image_res(y):
            q, k = par.qk(y)
            img = reference.render_rays(grid, q, k, o, d, spacing=vol.spacing, origin=vol.origin,
                                        step_length=problem.step_length,
                                        background=problem.background, jitter=xi,
                                        early_termination=problem.early_termination)
            return ((img - tgt) * w).ravel()

        model, rend = None, None
    elif jacobian in ("compressed", "full"):
        if model is None or model.mode != jacobian:
            model = DrjitModel(problem, z_fixed, jacobian)
        image_res = model.jax_function()
        rend = model.r
    elif jacobian == "bridge":
        rend = _renderer(problem, keep=problem.hit)
        f = jax_render_jvp(rend)
        tgt = jnp.asarray(problem.res_target)
        w = jnp.asarray(problem.res_weight)

        def image_res(y):
            q, k = par.qk(y)
            return ((f(q, k) - tgt) * w).ravel()

        model = None
    else:
        raise bad("fit", "jacobian", jacobian, "'compressed' (default), 'full' or 'bridge'")

    gain = float(gain)

    def fn(y, args):
        r = image_res(y)
        if problem.smoothness > 0:
            r = jnp.concatenate([r, par.prior_residual(y)])
        return gain * r, None

    return fn, rend, model, par


def _loss_fn(problem: FitProblem, z_fixed, kind: str, scale: float = 1.0,
             smooth_weight: float = ADAM_SMOOTH):
    """Scalar loss through jax_render_vjp: kind 'l2' (the problem's L) or 'adam'."""
    par = _Params(problem, z_fixed)
    rend = _renderer(problem, keep=problem.hit)
    f = jax_render_vjp(rend)
    tgt = jnp.asarray(problem.res_target)
    w = jnp.asarray(problem.res_weight)
    M = problem.n_residuals
    miss_sse = problem.miss_sse
    lam = problem.smoothness
    q_scale = problem.q_scale
    if kind == "l2":
        def loss(y, args):
            q, k = par.qk(y)
            r = (f(q, k) - tgt) * w
            out = 0.5 * (jnp.sum(r * r) + miss_sse) / M
            if lam > 0:
                pr = par.prior_residual(y)
                out = out + 0.5 * jnp.sum(pr * pr) / M
            return scale * out, None
    else:
        def loss(y, args):
            q, k = par.qk(y)
            r = (f(q, k) - tgt) * w
            l1 = jnp.sum(jnp.abs(r)) / M
            # the prior on the RGB emission table, in the problem's units q̂ = q/q_scale
            # (= softplus of the pre-activations Adam moves)
            smooth = jnp.mean(jnp.diff(q / q_scale, axis=0) ** 2)
            return l1 + smooth_weight * smooth, None
    return loss, rend, par


# ---------------------------------------------------------------------------------------
# runners: one object per solver kind with init / step / state I/O
# ---------------------------------------------------------------------------------------
class _OptxRunner:
    """Drives an optimistix solver with ``solver.init`` / ``step`` / ``terminate``."""

    least_squares = True

    def __init__(self, solver, fn, y0, f_struct, options):
        self.solver, self.fn = solver, fn
        self.options = dict(options)
        self.tags = frozenset()
        self.y = jnp.asarray(y0, jnp.float32)
        kw = dict(fn=fn, args=None, options=self.options, tags=self.tags)
        self._step = eqx.filter_jit(eqx.Partial(solver.step, **kw))
        self._term = eqx.filter_jit(eqx.Partial(solver.terminate, **kw))
        self.state = solver.init(fn, self.y, None, self.options, f_struct, None, self.tags)
        self._compiled = None
        self.compile_s = self.compile_cpu = 0.0

    def _compile(self):
        t, c = time.perf_counter(), time.process_time()
        self._compiled = self._step.lower(y=self.y, state=self.state).compile()
        self.compile_s = time.perf_counter() - t
        self.compile_cpu = time.process_time() - c

    def step(self):
        if self._compiled is None:
            self._compile()
        self.y, self.state, _ = self._compiled(y=self.y, state=self.state)
        done, result = self._term(y=self.y, state=self.state)
        return bool(done), result

    def loss_raw(self) -> float:
        """0.5·Σ residual² (least squares) or the minimised value, at ``self.y``."""
        fi = self.state.f_info
        if hasattr(fi, "residual"):
            r = fi.residual
            return float(0.5 * jnp.sum(r * r))
        return float(fi.f)

    def accepted_steps(self):
        n = getattr(self.state, "num_accepted_steps", None)
        return None if n is None else int(n)

    def state_arrays(self) -> list[np.ndarray]:
        return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(self.state, eqx.is_array))]

    def restore_state(self, arrays: list[np.ndarray]) -> bool:
        dyn, static = eqx.partition(self.state, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
        if len(leaves) != len(arrays) or any(
                np.shape(a) != np.shape(b) or np.asarray(a).dtype != np.asarray(b).dtype
                for a, b in zip(leaves, arrays)):
            return False
        new = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])
        self.state = eqx.combine(new, static)
        return True


class _AdamRunner:
    """Adam on the DiffDVR loss; state: y, first/second moments, step count."""

    least_squares = False

    def __init__(self, loss, y0, lr=ADAM_LR, betas=ADAM_BETAS, eps=ADAM_EPS):
        self.vg = jax.jit(jax.value_and_grad(lambda y: loss(y, None)[0]))
        self.y = np.asarray(y0, dtype=np.float64)
        self.m = np.zeros_like(self.y)
        self.v = np.zeros_like(self.y)
        self.t = 0
        self.lr, self.betas, self.eps = lr, betas, eps
        self._loss = float("nan")
        self.compile_s = self.compile_cpu = 0.0
        self._compiled = False

    def step(self):
        if not self._compiled:
            t, c = time.perf_counter(), time.process_time()
            self.vg = self.vg.lower(jnp.asarray(self.y, jnp.float32)).compile()
            self.compile_s = time.perf_counter() - t
            self.compile_cpu = time.process_time() - c
            self._compiled = True
        val, g = self.vg(jnp.asarray(self.y, jnp.float32))
        g = np.asarray(g, dtype=np.float64)
        self._loss = float(val)  # at the iterate before this update
        self._loss_y = self.y.copy()
        b1, b2 = self.betas
        self.t += 1
        self.m = b1 * self.m + (1 - b1) * g
        self.v = b2 * self.v + (1 - b2) * g * g
        mh = self.m / (1 - b1 ** self.t)
        vh = self.v / (1 - b2 ** self.t)
        self.y = self.y - self.lr * mh / (np.sqrt(vh) + self.eps)
        return False, None

    def accepted_steps(self):
        return None

    def state_arrays(self):
        return [self.m, self.v, np.asarray(self.t)]

    def restore_state(self, arrays) -> bool:
        if len(arrays) != 3 or np.shape(arrays[0]) != self.y.shape:
            return False
        self.m, self.v = np.asarray(arrays[0], np.float64), np.asarray(arrays[1], np.float64)
        self.t = int(arrays[2])
        return True


# ---------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------
@dataclass
class FitResult:
    """Outcome of :func:`fit`.

    ``z_best``: pre-activations (R, 4) of the best iterate (lowest loss L);
    ``tf``: its transfer function; ``history``: one dict per iteration (``iteration``,
    ``seconds`` — cumulative solver time, evaluation and checkpoints excluded —,
    ``loss``, ``heldout_psnr``); ``status``: ``converged``, ``max_steps``,
    ``time_budget``, ``interrupted`` or ``failed``."""

    solver: str
    problem: FitProblem
    z_best: np.ndarray
    tf: TransferFunction
    best_loss: float
    best_iteration: int
    iterations: int
    accepted_steps: int | None
    status: str
    history: list
    renderer_calls: dict
    solve_seconds: float
    solve_cpu_seconds: float
    wall_seconds: float
    compile_seconds: float
    seed: int
    init: str
    resumed_from: int | None = None
    options: dict = field(default_factory=dict)
    message: str = ""


def fingerprint(problem: FitProblem, solver: str, init: str, seed: int, jacobian: str) -> str:
    h = hashlib.sha1()
    h.update(problem.targets.tobytes())
    h.update(problem.free.tobytes())
    h.update(repr((solver, init, int(seed), jacobian, problem.knots, problem.smoothness,
                   problem.step, tuple(problem.background), problem.jitter_seed,
                   problem.early_termination, [c.eye for c in problem.cameras])).encode())
    if problem.weights is not None:
        h.update(problem.weights.tobytes())
    return h.hexdigest()


@contextmanager
def _sigint_to_flag(flag: dict):
    """First Ctrl-C sets ``flag['stop']`` (the loop stops after the iteration); a second
    one raises KeyboardInterrupt at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    prev = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if flag.get("stop"):
            raise KeyboardInterrupt
        flag["stop"] = True
        print("\n[fit] Ctrl-C: stopping after this iteration (again to stop at once)",
              file=sys.stderr, flush=True)

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, prev)


def _is_interrupt(e: BaseException) -> bool:
    """A KeyboardInterrupt, or one that surfaced through a JAX callback."""
    if isinstance(e, KeyboardInterrupt):
        return True
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, KeyboardInterrupt) or "KeyboardInterrupt" in str(e)[:2000]:
            return True
        e = e.__cause__ or e.__context__
        seen += 1
    return False


def lm_gain(model: "DrjitModel", y0, tau: float | None = None) -> float:
    """Residual gain g that sets optimistix LM's initial damping.

    ``optimistix.LevenbergMarquardt`` starts with λ = 1 in the units of the residuals
    (it solves (JᵀJ + λI)δ = −Jᵀr) and lowers it only after steps whose actual reduction
    is within 1 % of the predicted one, so its behaviour depends on how the residuals are
    scaled. Multiplying the residuals by ``g = 1/sqrt(τ·mean diag JᵀJ)`` (at the start,
    from the Jacobian the first step needs anyway) makes λ = τ relative to the mean
    curvature: near Gauss–Newton, with the trust region still rejecting bad steps (each
    rejection multiplies λ by 4). The minimiser does not change; the reported loss is
    divided by g². Measured on the CT head (docs/fitting.md): g = 1 needed 60 iterations
    for 88 dB held-out PSNR, τ = 1e-3 did not get there in 25, τ = 1e-6 took 19 and
    τ = 1e-8 (the default) 10."""
    tau = LM_TAU if tau is None else float(tau)
    _, Jc = model._compressed(y0)
    d = float(np.mean(np.asarray(Jc, np.float64) ** 2) * Jc.shape[0])  # mean diag of JcᵀJc
    if not (np.isfinite(d) and d > 0):
        return 1.0
    return float(1.0 / np.sqrt(tau * d))


def _make_runner(problem, solver, z0, z_fixed, y0, rtol, atol, jacobian, linear_solver,
                 gain=None, adam_smooth=ADAM_SMOOTH):
    if solver in ("lm", "gn", "lm_jax"):
        cal = None
        if gain is None:
            if solver == "gn":
                gain = 1.0  # Gauss–Newton is invariant to the residual scale
            else:  # calibrate on the Dr.Jit model (its first Jacobian is reused by lm)
                cal = DrjitModel(problem, z_fixed, "compressed")
                cal.mark_evaluated(y0)
                gain = lm_gain(cal, y0)
        reuse = cal if (solver != "lm_jax" and jacobian == "compressed") else None
        fn, rend, model, _ = _residual_fn(problem, z_fixed, solver, jacobian, gain, reuse)
        extra = cal if (cal is not None and cal is not model) else None
        # Normal(Cholesky) everywhere: on the M×P systems it is ~10x faster than QR (whose
        # XLA CPU implementation was also 2.4x slower on the tiny compressed system)
        ls = linear_solver if linear_solver is not None else lx.Normal(lx.Cholesky())
        if solver == "gn":
            s = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=ls)
        else:
            s = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=ls)
        n_img = problem.n_params + 1 if (solver != "lm_jax" and jacobian == "compressed") \
            else problem.res_target.size
        n_res = n_img + (4 * problem.knots - 4 if problem.smoothness > 0 else 0)
        f_struct = jax.ShapeDtypeStruct((n_res,), jnp.float32)
        run = _OptxRunner(s, fn, y0, f_struct, {"jac": "fwd"})
        run.loss_scale = 1.0 / (problem.n_residuals * gain ** 2)
        run.loss_offset = 0.5 * problem.miss_sse / problem.n_residuals
        run.gain = gain
        run.extra_renderer = None if extra is None else extra.r
        return run, rend, model
    if solver == "bfgs":
        scale = float(problem.n_residuals)  # M·L: optimistix BFGS starts from an identity
        # inverse Hessian, so the loss should have O(1) curvature (L itself: 1e-4 steps)
        loss, rend, _ = _loss_fn(problem, z_fixed, "l2", scale)
        s = optx.BFGS(rtol=rtol, atol=atol)
        run = _OptxRunner(s, loss, y0, jax.ShapeDtypeStruct((), jnp.float32), {})
        run.loss_scale, run.loss_offset = 1.0 / scale, 0.0
        return run, rend, None
    if solver == "adam":
        loss, rend, _ = _loss_fn(problem, z_fixed, "adam", smooth_weight=adam_smooth)
        run = _AdamRunner(loss, y0)
        return run, rend, None
    raise bad("fit", "solver", solver, f"one of {list(SOLVERS)}")


def fit(problem: FitProblem, solver: str = "lm", *, init: str = "flat", seed: int = 0,
        max_steps: int | None = None, time_budget: float | None = None,
        rtol: float | None = None, atol: float | None = None, run_dir=None,
        resume: bool = False, checkpoint: bool = True, callback=None, progress: bool = True,
        jacobian: str = "compressed", linear_solver=None, trace_heldout: bool = True,
        patience: int | None = None, stall_rtol: float = 1e-3, ftol: float = 1e-12,
        adam_smooth: float = ADAM_SMOOTH) -> FitResult:
    """Fit the problem's transfer function (see the module docstring).

    Args:
        problem: the :class:`FitProblem`.
        solver: one of ``lm``, ``gn``, ``bfgs``, ``adam``, ``lm_jax``.
        init: ``"flat"`` (q = q_scale, κ = κ_scale everywhere) or ``"scene"`` (the
            problem's ``init_tf``). Adam ignores it: its start is random normal
            pre-activations drawn from ``seed`` (the DiffDVR protocol).
        seed: seeds every random choice (Adam's start); the same seed gives the same run
            (up to Dr.Jit's float32 scatter order, which is not deterministic).
        max_steps: total iterations (default per solver: :data:`DEFAULTS`).
        time_budget: stop after this many seconds of this call (None: no limit).
        rtol, atol: optimistix stopping tolerances (Cauchy test on y and the residuals).
        run_dir: where ``checkpoint.npz`` goes (None: no checkpoints).
        resume: continue from ``run_dir/checkpoint.npz`` (exact solver state).
        callback: ``callback(info: dict)`` after every iteration; raising
            KeyboardInterrupt there stops the fit like Ctrl-C.
        jacobian: ``"compressed"``, ``"full"`` or ``"bridge"`` (LM/GN, see above).
        linear_solver: a lineax solver for LM/GN (default ``Normal(Cholesky())``).
        trace_heldout: render the held-out views after every iteration (for the trace).
        patience, stall_rtol: LM/GN/BFGS/lm_jax also stop ("stalled") when the best loss
            has not dropped by the fraction ``stall_rtol`` (default 0.1 %) within
            ``patience`` iterations (default 10; BFGS 200, its progress comes in bursts):
            at float32 round-off optimistix keeps taking or rejecting tiny steps and its
            own Cauchy test rarely fires.
        ftol: they stop ("converged") once the loss L (½·mean squared residual) is below
            this: 1e-12 is an RMS residual of 1.4e-6 of the peak radiance, ~117 dB, beyond
            which exact synthetic targets only lose float32 digits.
    """
    t_wall = time.perf_counter()
    if solver not in SOLVERS:
        raise bad("fit", "solver", solver, f"one of {list(SOLVERS)}")
    if not isinstance(problem, FitProblem):
        raise bad("fit", "problem", problem, "a fit.FitProblem")
    d = DEFAULTS[solver]
    max_steps = d["max_steps"] if max_steps is None else int(max_steps)
    if max_steps < 1:
        raise bad("fit", "max_steps", max_steps, "an integer >= 1")
    rtol = d["rtol"] if rtol is None else float(rtol)
    atol = d["atol"] if atol is None else float(atol)
    if time_budget is not None and not (time_budget > 0):
        raise bad("fit", "time_budget", time_budget, "seconds > 0 or None")
    if init not in ("flat", "scene"):
        raise bad("fit", "init", init, "'flat' or 'scene'")
    ck_path = None if run_dir is None else Path(run_dir) / CHECKPOINT_NAME
    if resume and ck_path is None:
        raise bad("fit", "resume", resume, "False, or True together with run_dir")
    fp = fingerprint(problem, solver, init, seed, jacobian + (f"/{adam_smooth}" if solver == "adam" else ""))
    if patience is None:
        patience = 200 if solver == "bfgs" else 10

    # -- start point ----------------------------------------------------------------
    if solver == "adam":
        rng = np.random.default_rng(int(seed))
        z0 = rng.standard_normal((problem.knots, 4))
    else:
        z0 = problem.start_z(init)
    z_fixed = z0.copy()
    y0 = problem.z_to_y(z0)

    meta0, arrays0 = None, None
    if resume:
        meta0, arrays0 = load_checkpoint(ck_path)
        if meta0.get("fingerprint") != fp:
            raise bad("fit", "resume", str(ck_path),
                      "a checkpoint of the same problem, solver, init and seed (this one was "
                      f"written by solver {meta0.get('solver')!r}, init {meta0.get('init')!r}, "
                      f"seed {meta0.get('seed')!r} or for other targets/knots/settings)")
        z_fixed = np.asarray(arrays0["z_fixed"], dtype=np.float64)
        y0 = np.asarray(arrays0["y"], dtype=np.float64)

    runner, rend, model = _make_runner(problem, solver, z0, z_fixed, y0, rtol, atol, jacobian,
                                       linear_solver,
                                       gain=None if meta0 is None else meta0.get("gain"),
                                       adam_smooth=adam_smooth)
    ho_rend = _renderer(problem, problem.heldout) if (problem.heldout and trace_heldout) else None

    history: list = []
    it0 = 0
    best = {"loss": float("inf"), "y": np.asarray(y0, np.float64), "it": 0}
    solve_s = solve_cpu = 0.0
    calls0 = {"forward": 0, "adjoint": 0, "jvp": 0, "jacobian": 0}
    resumed_from = None
    if meta0 is not None:
        it0 = int(meta0["iteration"])
        resumed_from = it0
        history = list(meta0.get("history", []))
        best = {"loss": float(meta0["best_loss"]), "y": np.asarray(arrays0["y_best"], np.float64),
                "it": int(meta0["best_iteration"])}
        solve_s = float(meta0.get("solve_seconds", 0.0))
        solve_cpu = float(meta0.get("solve_cpu_seconds", 0.0))
        calls0 = dict(meta0.get("renderer_calls", calls0))
        n_state = int(meta0.get("n_state", 0))
        st = [arrays0[f"state_{i:03d}"] for i in range(n_state)]
        if n_state and runner.restore_state(st):
            if model is not None:
                model.mark_evaluated(runner.y)  # the restored state linearises there
        else:
            warnings.warn("fit: the checkpoint's solver state does not fit this solver; "
                          "continuing from its current iterate with a fresh solver state")

    def calls():
        if solver == "lm_jax":  # JAX passes: linearize's primal, one JVP, one P-tangent jacfwd
            n = it - it0
            c = {"forward": n, "jvp": n, "jacobian": n}
        else:
            c = rend.counts.as_dict() if rend is not None else {}
        out = {k: int(calls0.get(k, 0)) + int(c.get(k, 0)) for k in ("forward", "adjoint", "jvp", "jacobian")}
        ext = getattr(runner, "extra_renderer", None)
        n_cal = int(calls0.get("calibration_jacobian", 0)) + (ext.counts.jacobian if ext is not None else 0)
        if n_cal:
            out["calibration_jacobian"] = n_cal  # Dr.Jit replays that only set the LM gain
        return out

    def loss_of_runner():
        if isinstance(runner, _AdamRunner):
            return None
        return runner.loss_raw() * runner.loss_scale + runner.loss_offset

    def current_y():
        return np.asarray(runner.y, dtype=np.float64)

    last_psnr = {"y": None, "v": None}

    def heldout_psnr(y):
        if ho_rend is None:
            return None
        if last_psnr["y"] is not None and np.array_equal(last_psnr["y"], y):
            return last_psnr["v"]
        z = problem.y_to_z(y, z_fixed)
        q, k = problem.z_to_qk(z)
        img = ho_rend.render(q, k).reshape(problem.heldout_targets.shape)
        v = psnr(img, problem.heldout_targets)
        last_psnr.update(y=y.copy(), v=v)
        return v

    def save(it, status):
        if ck_path is None or not checkpoint:
            return
        st = runner.state_arrays()
        if sum(a.nbytes for a in st) > 256 * 2 ** 20:
            st = []  # too big (lm_jax's linearisation): resume from the iterate, fresh state
        meta = {"solver": solver, "init": init, "seed": int(seed), "iteration": it,
                "best_loss": best["loss"], "best_iteration": best["it"], "history": history,
                "solve_seconds": solve_s, "solve_cpu_seconds": solve_cpu, "renderer_calls": calls(), "fingerprint": fp,
                "n_state": len(st), "status": status, "jacobian": jacobian,
                "gain": getattr(runner, "gain", None),
                "knots": problem.knots}
        arrays = {"y": current_y(), "y_best": best["y"], "z_fixed": z_fixed}
        arrays.update({f"state_{i:03d}": a for i, a in enumerate(st)})
        save_checkpoint(ck_path, meta, arrays)

    flag = {"stop": False}
    stall = {"ref": best["loss"], "it": it0}
    status = "max_steps"
    message = ""
    it = it0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, initial=min(it0, max_steps), desc=f"fit {solver}",
                   unit="it", dynamic_ncols=True, file=sys.stderr)
    t_call = time.perf_counter()
    try:
        with _sigint_to_flag(flag):
            if it0 >= max_steps:
                status = "max_steps"
            while it < max_steps:
                t0, c0 = time.perf_counter(), time.process_time()
                done, result = runner.step()
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                if it == it0:
                    dt -= runner.compile_s  # report compilation separately
                    dc -= runner.compile_cpu
                solve_s += dt
                solve_cpu += dc
                it += 1
                if isinstance(runner, _AdamRunner):
                    # Adam's own loss (L1 + prior), at the iterate before this update
                    loss_y, y_now = runner._loss, runner._loss_y
                else:
                    loss_y, y_now = loss_of_runner(), current_y()
                if np.isfinite(loss_y) and loss_y < best["loss"]:
                    best = {"loss": float(loss_y), "y": y_now.copy(), "it": it}
                hp = heldout_psnr(y_now) if trace_heldout else None
                rec = {"iteration": it, "seconds": solve_s, "cpu_seconds": solve_cpu,
                       "loss": loss_y, "heldout_psnr": hp}
                history.append(rec)
                if bar is not None:
                    bar.update(1)
                    post = {"loss": f"{loss_y:.4g}"}
                    if hp is not None:
                        post["heldout_psnr"] = f"{hp:.2f}"
                    bar.set_postfix(post)
                if solver != "adam" and done:
                    status = "converged"
                    message = str(result)
                if solver != "adam" and ftol and np.isfinite(loss_y) and loss_y < ftol:
                    status = "converged"
                    message = f"loss below ftol = {ftol:g}"
                if np.isfinite(loss_y) and loss_y < stall["ref"] * (1 - stall_rtol):
                    stall.update(ref=loss_y, it=it)
                elif solver != "adam" and patience and it - stall["it"] >= patience:
                    status = "stalled"
                st_now = "running"
                save(it, st_now)
                if callback is not None:
                    callback(dict(rec, solver=solver, y=y_now, calls=calls()))
                if status in ("converged", "stalled"):
                    break
                if flag["stop"]:
                    status = "interrupted"
                    break
                if time_budget is not None and time.perf_counter() - t_call > time_budget:
                    status = "time_budget"
                    break
    except BaseException as e:  # noqa: BLE001 - Ctrl-C through JAX shows up wrapped
        if not _is_interrupt(e):
            raise
        status = "interrupted"
    finally:
        if bar is not None:
            bar.close()
    if status != "interrupted" or it > it0:
        save(it, status)
    z_best = problem.y_to_z(best["y"], z_fixed)
    return FitResult(
        solver=solver, problem=problem, z_best=z_best, tf=problem.z_to_tf(z_best),
        best_loss=best["loss"], best_iteration=best["it"], iterations=it,
        accepted_steps=runner.accepted_steps(), status=status, history=history,
        renderer_calls=calls(), solve_seconds=solve_s, solve_cpu_seconds=solve_cpu,
        wall_seconds=time.perf_counter() - t_wall, compile_seconds=runner.compile_s,
        seed=int(seed), init=("random_normal" if solver == "adam" else init),
        resumed_from=resumed_from,
        options={"max_steps": max_steps, "rtol": rtol, "atol": atol, "time_budget": time_budget,
                 "jacobian": jacobian if solver in ("lm", "gn") else None,
                 "residual_gain": getattr(runner, "gain", None), "lm_tau": LM_TAU,
                 "patience": patience, "stall_rtol": stall_rtol, "ftol": ftol,
                 "adam_smooth": adam_smooth if solver == "adam" else None},
        message=message)
