"""The image term of a fit on the Dr.Jit renderer: residuals, Jacobian, normal equations.

Residuals of the free pre-activations ``y`` (``fit.params``) over the training pixels
whose rays hit the volume box: ``r = w·(img(q(y), κ(y)) − target)`` (M' = 4·hits values).

**Normal equations, accumulated by blocks.** The rays are cut into blocks (each view's hit
rays, at most ``block_rays`` per block, in view order). A block's Dr.Jit Jacobian replay
(``dvr.jax.DrjitRenderer.jacobian``: every pixel's derivative with respect to every knot)
is contracted at once into [`NormalBlocks`][fit.model.NormalBlocks] — the R-space sums ``Σ wJ_qᵀ wJ_q``,
``Σ wJ_κᵀ wJ_κ``, ``Σ wJ_qᵀ wJ_κ``, ``Σ wJᵀ r`` and ``Σ r²`` in float64, using the block
structure (∂RGB_c/∂q_{k,c'} = 0 for c ≠ c', ∂A/∂q = 0) — and the blocks are summed in a
fixed order, so the result does not depend on how the blocks are shared between workers.
[`NormalBlocks.assemble`][fit.model.NormalBlocks.assemble] restricts them to the free knots and applies the softplus
chain rule: ``G = [J r]ᵀ[J r]`` ((P+1)×(P+1)).

**The prior.** With a curvature prior of weight λ ([`fit.params.CurvaturePrior`][fit.params.CurvaturePrior])
the residual vector has the rows ``p = √(λM)·L·θ(y)`` as well; their Gram matrix
``[J_p p]ᵀ[J_p p]`` (``J_p = √(λM)·L·∂θ/∂y``) is added to G, so the compressed residual
below carries the prior too. **Robust losses** (`fit.robust`) replace each image
residual by ``r̃ = ψ(r)`` and its Jacobian row by ``ψ'(r)·J`` before the sums.

**Compression.** With ``G = UᵀU`` (Cholesky, U upper triangular), the compressed residual
``r_c = U[:, P]`` and its Jacobian ``J_c = U[:, :P]`` satisfy ``‖J_c δ + r_c‖ = ‖J δ + r‖``
for every step δ and ``‖r_c‖ = ‖r‖`` (U = QᵀB for the thin QR B = [J r] = QU), so
Levenberg–Marquardt and Gauss–Newton take exactly the steps of the full problem, their
trust-region tests see the true loss, and the linear algebra is (P+1)×P instead of M'×P.

``mode="full"`` keeps the plain path: ``residual(y)`` is the (M',) vector and the tangent
callback returns rows of the full M'×P Jacobian (one replay, kept for the iterate).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from dvr.errors import bad
from dvr.jax import CallCounts, DrjitRenderer

from .blas import blas_threads

__all__ = ["DrjitModel", "LocalBlocks", "NormalBlocks", "SeriesRenderer", "ray_blocks",
           "lm_gain", "LM_TAU", "BLOCK_RAYS"]

#: LM damping relative to the mean curvature at the start: see [`lm_gain`][fit.model.lm_gain]
LM_TAU = 1e-8
#: most rays in one Jacobian block (bounds the N·R·5 float32 Jacobian of a replay)
BLOCK_RAYS = 1 << 16


@dataclass
class NormalBlocks:
    """R-space sums of one or more ray blocks (float64): ``Aqq[c] = Σ (wJq)ᵀ(wJq)`` per
    channel (R, R), ``Akk = Σ_c (wJκ_c)ᵀ(wJκ_c)`` (R, R), ``Aqk[c] = Σ (wJq)ᵀ(wJκ_c)``,
    ``gq[c] = Σ (wJq)ᵀ r_c`` (R,), ``gk = Σ_c (wJκ_c)ᵀ r_c`` (R,) and ``sse = Σ r²``."""

    Aqq: np.ndarray
    Akk: np.ndarray
    Aqk: np.ndarray
    gq: np.ndarray
    gk: np.ndarray
    sse: float

    @staticmethod
    def zeros(R: int) -> "NormalBlocks":
        return NormalBlocks(np.zeros((3, R, R)), np.zeros((R, R)), np.zeros((3, R, R)),
                            np.zeros((3, R)), np.zeros(R), 0.0)

    def __add__(self, o: "NormalBlocks") -> "NormalBlocks":
        return NormalBlocks(self.Aqq + o.Aqq, self.Akk + o.Akk, self.Aqk + o.Aqk,
                            self.gq + o.gq, self.gk + o.gk, self.sse + o.sse)

    @staticmethod
    def of(img, Jq, Jk, target, weight, robust=None) -> "NormalBlocks":
        """The sums of one block from its images ``(n, 4)``, compact Jacobian ``Jq (n, R)``
        and ``Jk (n, R, 4)`` (``DrjitRenderer.jacobian``), targets and weights ``(n, 4)``;
        ``robust`` (a `fit.robust.RobustLoss`) transforms the residuals."""
        w = np.asarray(weight, np.float64)
        res = (np.asarray(img, np.float64) - target) * w
        if robust is not None:
            res, d = robust.transform(res)
            w = w * d
        R = Jq.shape[1]
        Wq = [np.multiply(Jq, w[:, c:c + 1]) for c in range(3)]
        Wk = [np.multiply(Jk[:, :, c], w[:, c:c + 1]) for c in range(4)]
        same_rgb = bool(np.all(w[:, 0] == w[:, 1]) and np.all(w[:, 0] == w[:, 2]))
        A0 = Wq[0].T @ Wq[0]
        Aqq = np.stack([A0] * 3 if same_rgb else [A0] + [Wq[c].T @ Wq[c] for c in (1, 2)])
        Akk = sum(Wk[c].T @ Wk[c] for c in range(4))
        Aqk = np.stack([Wq[c].T @ Wk[c] for c in range(3)])
        gq = np.stack([Wq[c].T @ res[:, c] for c in range(3)])
        gk = sum(Wk[c].T @ res[:, c] for c in range(4))
        return NormalBlocks(Aqq, np.asarray(Akk).reshape(R, R), Aqk, gq, np.asarray(gk),
                            float(np.sum(res * res)))

    def theta_system(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(H, g, sse)`` over every knot in θ = (q, κ) (index 4k + c): the Gauss–Newton
        matrix ``H = JᵀJ`` (4R × 4R), the gradient ``g = Jᵀr`` (4R) and ``Σ r²``."""
        R = self.Akk.shape[0]
        H = np.zeros((4 * R, 4 * R))
        g = np.zeros(4 * R)
        k = 4 * np.arange(R) + 3
        H[np.ix_(k, k)] = self.Akk
        g[k] = self.gk
        for c in range(3):
            i = 4 * np.arange(R) + c
            H[np.ix_(i, i)] = self.Aqq[c]
            H[np.ix_(i, k)] = self.Aqk[c]
            H[np.ix_(k, i)] = self.Aqk[c].T
            g[i] = self.gq[c]
        return H, g, self.sse

    def assemble(self, params, z) -> np.ndarray:
        """``G = [J r]ᵀ[J r]`` ((P+1)×(P+1), float64) over the free knots of ``params``
        ([`fit.params.Parametrisation`][fit.params.Parametrisation]) at pre-activations ``z``, the softplus chain
        rule applied; unknown order: 4 per free knot (q_r, q_g, q_b, κ)."""
        F = params.free_index
        nf, P = F.size, params.n_params
        dq, dk = params.chain(np.asarray(z, np.float64)[F])
        G = np.zeros((P + 1, P + 1))
        ik = 4 * np.arange(nf) + 3
        sub = np.ix_(F, F)
        G[np.ix_(ik, ik)] = self.Akk[sub] * np.outer(dk, dk)
        G[ik, P] = G[P, ik] = self.gk[F] * dk
        for c in range(3):
            iq = 4 * np.arange(nf) + c
            G[np.ix_(iq, iq)] = self.Aqq[c][sub] * np.outer(dq[:, c], dq[:, c])
            B = self.Aqk[c][sub] * np.outer(dq[:, c], dk)
            G[np.ix_(iq, ik)] = B
            G[np.ix_(ik, iq)] = B.T
            G[iq, P] = G[P, iq] = self.gq[c][F] * dq[:, c]
        G[P, P] = self.sse
        return G


def ray_blocks(problem, block_rays: int = BLOCK_RAYS, views=None) -> list[np.ndarray]:
    """Indices (into the problem's rays) of the hit rays, one array per block: each
    view's hit rays in order (of ``views``, default every training view), cut into runs of
    at most ``block_rays``."""
    out, starts = [], np.cumsum([0] + [c.pixels for c in problem.cameras])
    hit = problem.hit
    for v in (range(len(problem.cameras)) if views is None else views):
        a, b = starts[v], starts[v + 1]
        idx = a + np.nonzero(hit[a:b])[0]
        for i in range(0, idx.size, block_rays):
            out.append(idx[i:i + block_rays])
    return out


class LocalBlocks:
    """The ray blocks of a problem's training views (or of ``views`` of them), rendered in
    this process: the block evaluator of [`DrjitModel`][fit.model.DrjitModel]. ``blocks``: optionally a
    range ``(start, stop)`` of those blocks ([`ray_blocks`][fit.model.ray_blocks] order) to keep — a worker's
    share. A distributed evaluator (``fit.distributed``) has the same methods over the
    same blocks in the same order, so that the sums over blocks come out the same to the
    bit.

    Each block keeps its Dr.Jit renderer (``dvr.jax.DrjitRenderer`` over the block's rays,
    in the volume of the block's view: a block never spans two views) and its targets and
    weights (float64 ``(n, 4)``)."""

    def __init__(self, problem, views=None, block_rays: int = BLOCK_RAYS, blocks=None):
        self.problem, self.views = problem, None if views is None else [int(v) for v in views]
        runs = ray_blocks(problem, block_rays, self.views)
        if blocks is not None:
            a, b = (int(x) for x in blocks)
            if not 0 <= a < b <= len(runs):
                raise bad("LocalBlocks", "blocks", blocks, f"a range (start, stop) within the "
                                                          f"{len(runs)} ray blocks")
            runs = runs[a:b]
        self.index = np.concatenate(runs) if runs else np.zeros(0, np.int64)
        index = np.nonzero(problem.hit)[0]
        pos = np.full(problem.rays.count, -1)
        pos[index] = np.arange(index.size)
        starts = np.cumsum([0] + [c.pixels for c in problem.cameras])
        vols = getattr(problem, "volumes", None) or [problem.volume]
        vview = getattr(problem, "view_volumes", None) or [0] * len(problem.cameras)
        self.blocks = []
        for idx in runs:
            view = int(np.searchsorted(starts, idx[0], side="right")) - 1
            r = DrjitRenderer(vols[vview[view]], problem.cameras, problem.knots, problem.settings,
                              keep=idx, rays=problem.rays)
            j = pos[idx]
            self.blocks.append((r, problem.res_target[j].astype(np.float64),
                                problem.res_weight[j].astype(np.float64)))

    @property
    def rays(self) -> int:
        """The number of rays in the blocks."""
        return sum(r.n for r, _, _ in self.blocks)

    def normal_blocks(self, q, k, robust=None) -> list[NormalBlocks]:
        """One [`NormalBlocks`][fit.model.NormalBlocks] per block at knot values ``(q, κ)`` (one primal render
        and one Jacobian replay each), in block order."""
        with blas_threads(1):
            return [NormalBlocks.of(*r.jacobian(q, k), tgt, w, robust)
                    for r, tgt, w in self.blocks]

    def images(self, q, k) -> np.ndarray:
        """RGBA ``(n, 4)`` of every block's rays, concatenated in block order."""
        return np.concatenate([r.render(q, k) for r, _, _ in self.blocks])

    def jacobians(self, q, k) -> list[tuple]:
        """Every block's ``(img, Jq, Jk)`` (``DrjitRenderer.jacobian``), in block order."""
        with blas_threads(1):
            return [r.jacobian(q, k) for r, _, _ in self.blocks]

    def renderer(self) -> "SeriesRenderer":
        """The rays of these blocks as one renderer with ``DrjitRenderer``'s interface
        (``render``, ``render_for_vjp``, ``vjp``, ``jvp_batch``; rays in the blocks' order)
        for the solvers that take gradients or JVPs of the images (BFGS, Adam, the
        ``bridge`` Jacobian): [`SeriesRenderer.hits`][fit.model.SeriesRenderer.hits] — a new one, with its own pass
        counts, for each objective."""
        return SeriesRenderer.hits(self.problem, keep=self.index)


class SeriesRenderer:
    """``dvr.jax.DrjitRenderer``'s interface (``n``, ``counts``, ``render``,
    ``render_for_vjp``, ``vjp``, ``jvp_batch``) over views that may see different volumes
    of a series: one ``DrjitRenderer`` per volume over its views' rays, the outputs put
    back in ray order and the VJPs summed. With one volume it *is* one ``DrjitRenderer``
    (the same passes, the same numbers).

    ``volumes``: the series; ``cameras`` and ``view_volume`` (an index into ``volumes`` per
    camera); ``keep``: optional boolean mask or index array of the cameras' rays (camera
    order, as ``DrjitRenderer``); ``rays``: the cameras' rays when known (jitter offsets
    drawn over all cameras)."""

    def __init__(self, volumes, cameras, view_volume, knots: int, settings, keep=None, rays=None):
        from dvr.model import Rays

        cams = list(cameras)
        vols = list(volumes)
        vv = np.asarray(view_volume, np.int64)
        if vv.shape != (len(cams),) or (vv.size and (vv.min() < 0 or vv.max() >= len(vols))):
            raise bad("SeriesRenderer", "view_volume", view_volume,
                      f"{len(cams)} indices in [0, {len(vols)})")
        used = sorted(set(vv.tolist()))
        if len(used) <= 1:
            self.parts = [(None, DrjitRenderer(vols[used[0] if used else 0], cams, knots, settings,
                                               keep=keep, rays=rays))]
        else:
            if rays is None:
                rays = Rays.for_settings(cams, vols[0], settings)
            ray_vol = np.repeat(vv, [c.pixels for c in cams])
            sel = np.arange(rays.count) if keep is None else np.arange(rays.count)[keep]
            self.parts = []
            for v in used:
                mine = np.nonzero(ray_vol[sel] == v)[0]  # positions in the output
                if mine.size:
                    self.parts.append((mine, DrjitRenderer(vols[v], cams, knots, settings,
                                                           keep=sel[mine], rays=rays)))
        self.n = sum(r.n for _, r in self.parts)
        self.knots = self.parts[0][1].knots
        #: passes over all rays: every call reaches every part, so the first part's counts
        self.counts = self.parts[0][1].counts

    @staticmethod
    def hits(problem, keep=None) -> "SeriesRenderer":
        """The hit rays of a problem's training views, or the rays ``keep`` (indices into
        the problem's rays, in increasing order)."""
        keep = problem.hit if keep is None else np.asarray(keep)
        return SeriesRenderer(getattr(problem, "volumes", None) or [problem.volume], problem.cameras,
                              getattr(problem, "view_volumes", None) or [0] * len(problem.cameras),
                              problem.knots, problem.settings, keep=keep, rays=problem.rays)

    def _gather(self, fn, width: int = 4, lead=()) -> np.ndarray:
        if len(self.parts) == 1:
            return fn(self.parts[0][1])
        out = np.zeros(lead + (self.n, width), np.float32)
        for pos, r in self.parts:
            out[..., pos, :] = fn(r)
        return out

    def render(self, emission, absorption) -> np.ndarray:
        """Images (n, 4) for the TF."""
        return self._gather(lambda r: r.render(emission, absorption))

    def render_for_vjp(self, emission, absorption) -> np.ndarray:
        """Images (n, 4), keeping each part's AD graph for the [`vjp`][fit.model.SeriesRenderer.vjp] that follows."""
        return self._gather(lambda r: r.render_for_vjp(emission, absorption))

    def vjp(self, emission, absorption, cotangent) -> tuple[np.ndarray, np.ndarray]:
        """``(∂⟨ct, img⟩/∂q (R, 3), ∂⟨ct, img⟩/∂κ (R,))``, summed over the parts."""
        if len(self.parts) == 1:
            return self.parts[0][1].vjp(emission, absorption, cotangent)
        ct = np.asarray(cotangent, np.float32).reshape(self.n, 4)
        dq, dk = 0.0, 0.0
        for pos, r in self.parts:
            a, b = r.vjp(emission, absorption, ct[pos])
            dq, dk = dq + a, dk + b
        return np.asarray(dq, np.float32), np.asarray(dk, np.float32)

    def jvp_batch(self, emission, absorption, t_emission, t_absorption) -> np.ndarray:
        """Directional derivatives (B, n, 4) for B tangents (``DrjitRenderer.jvp_batch``)."""
        B = np.asarray(t_absorption).reshape(-1, self.knots).shape[0]
        return self._gather(lambda r: r.jvp_batch(emission, absorption, t_emission, t_absorption),
                            lead=(B,))


def prior_gram(problem, lam: float, z, params=None) -> np.ndarray:
    """``[J_p p]ᵀ[J_p p]`` ((P+1)×(P+1)) of the prior rows ``p = √(λM)·L·θ`` at ``z`` over
    the free knots (the unknown order of [`NormalBlocks.assemble`][fit.model.NormalBlocks.assemble])."""
    par = params or problem.params
    P = par.n_params
    G = np.zeros((P + 1, P + 1))
    if lam <= 0:
        return G
    z = np.asarray(z, np.float64)
    a = np.sqrt(lam * problem.n_residuals)
    L = problem.prior.matrix()
    cols = (4 * par.free_index[:, None] + np.arange(4)[None, :]).ravel()
    dq, dk = par.chain(z)
    dtheta = np.concatenate([dq, dk[:, None]], axis=1).ravel()
    Jp = a * L[:, cols] * dtheta[cols][None, :]
    rp = a * (L @ par.theta(z).ravel())
    B = np.concatenate([Jp, rp[:, None]], axis=1)
    return B.T @ B


class DrjitModel:
    """Residuals of the free pre-activations ``y`` and their Jacobian, on Dr.Jit (module
    docstring); ``mode`` is ``"compressed"`` (default, the prior of weight ``lam`` inside)
    or ``"full"`` (image residuals only; the caller appends the prior's). ``robust``: a
    `fit.robust.RobustLoss` or None. ``evaluator``: what renders the ray blocks —
    [`LocalBlocks`][fit.model.LocalBlocks] (default) or a distributed one with the same methods."""

    def __init__(self, problem, z_fixed, mode: str = "compressed", block_rays: int = BLOCK_RAYS,
                 *, lam: float = 0.0, robust=None, evaluator=None):
        if mode not in ("compressed", "full"):
            raise bad("DrjitModel", "mode", mode, "'compressed' or 'full'")
        self.p = problem
        self.par = problem.params
        self.mode = mode
        self.lam, self.robust = float(lam), robust
        self.z_fixed = np.asarray(z_fixed, dtype=np.float64)
        self.P = problem.n_params
        self.counts = CallCounts()
        self.evaluator = LocalBlocks(problem, block_rays=block_rays) if evaluator is None else evaluator
        self.target = problem.res_target.astype(np.float32)
        self.w = problem.res_weight.astype(np.float32)
        self.M = int(self.target.size)
        self.out_size = self.P + 1 if mode == "compressed" else self.M
        self._cache: dict = {}
        self._blocks: dict = {}
        self._evaluated: set = set()
        self.ridge_used = 0
        self.skipped_jvp = 0

    def qk(self, y):
        """``(z, q, κ)`` of the free pre-activations ``y``."""
        z = self.par.z_of_y(np.asarray(y, dtype=np.float64).reshape(-1)[: self.P], self.z_fixed)
        q, k = self.par.qk(z)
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

    # -- normal equations -------------------------------------------------------------
    def normal_blocks(self, q, k) -> NormalBlocks:
        """The [`NormalBlocks`][fit.model.NormalBlocks] of all ray blocks at knot values ``(q, κ)``: one
        primal render and one Jacobian replay per block, summed in block order."""
        total = NormalBlocks.zeros(self.p.knots)
        for b in self.evaluator.normal_blocks(q, k, self.robust):
            total = total + b
        self.counts.forward += 1
        self.counts.jacobian += 1
        return total

    def share_blocks(self, other: "DrjitModel | None") -> None:
        """Reuse ``other``'s cached [`NormalBlocks`][fit.model.NormalBlocks] (they do not depend on λ) when it
        renders with the same kind of evaluator and the same robust loss."""
        if (other is not None and other is not self and other.robust == self.robust
                and type(other.evaluator) is type(self.evaluator)):
            self._blocks.update(other._blocks)

    def blocks_at(self, y) -> NormalBlocks:
        """[`normal_blocks`][fit.model.DrjitModel.normal_blocks] at the free pre-activations ``y`` (the last few cached)."""
        y, key = self._key(y)
        if key not in self._blocks:
            while len(self._blocks) >= 4:
                self._blocks.pop(next(iter(self._blocks)))
            _, q, k = self.qk(y)
            self._blocks[key] = self.normal_blocks(q, k)
        return self._blocks[key]

    def compressed(self, y):
        """``(r_c (P+1,), J_c (P+1, P))`` float32 at ``y`` (module docstring; cached)."""
        y, key = self._key(y)
        hit = self._lookup(key)
        if hit is not None:
            return hit
        z, _, _ = self.qk(y)
        G = self.blocks_at(y).assemble(self.par, z) + prior_gram(self.p, self.lam, z)
        U = self._cholesky_upper(G)
        P = self.P
        out = (U[:, P].astype(np.float32), np.ascontiguousarray(U[:, :P], dtype=np.float32))
        return self._remember(key, out)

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
        return np.sqrt(np.maximum(w_, 0))[:, None] * V.T

    # -- full -------------------------------------------------------------------------
    def _images(self, q, k):
        return self.evaluator.images(q, k)

    def raw_residuals(self, y) -> np.ndarray:
        """The image residuals ``w·(img − target)`` at ``y`` (n, 4), before any robust
        transform (one primal render)."""
        _, q, k = self.qk(y)
        self.counts.forward += 1
        return (self._images(q, k) - self.target) * self.w

    def residual_full(self, y) -> np.ndarray:
        _, q, k = self.qk(y)
        img = self._images(q, k)
        self.counts.forward += 1
        r = (img - self.target) * self.w
        if self.robust is not None:
            r = self.robust.transform(r)[0]
        return r.reshape(-1).astype(np.float32)

    def jacobian_T(self, y) -> np.ndarray:
        """Full Jacobian, transposed: float32 (P, M')."""
        y, key = self._key(y)
        hit = self._lookup(key)
        if hit is not None:
            return hit
        z, q, k = self.qk(y)
        parts = self.evaluator.jacobians(q, k)
        self.counts.forward += 1
        self.counts.jacobian += 1
        img = np.concatenate([p[0] for p in parts])
        Jq = np.concatenate([p[1] for p in parts])
        Jk = np.concatenate([p[2] for p in parts])
        w = self.w
        if self.robust is not None:
            w = (w * self.robust.transform((img - self.target) * self.w)[1]).astype(np.float32)
        F = self.par.free_index
        dq, dk = (v.astype(np.float32) for v in self.par.chain(z[F]))
        n = Jq.shape[0]
        JT = np.zeros((F.size, 4, n, 4), dtype=np.float32)
        JqF = np.ascontiguousarray(Jq[:, F].T)  # (nf, n)
        for c in range(3):
            JT[:, c, :, c] = JqF * dq[:, c:c + 1] * w[None, :, c]
        JT[:, 3] = np.transpose(Jk[:, F, :], (1, 0, 2)) * dk[:, None, None] * w[None]
        return self._remember(key, JT.reshape(self.P, self.M))

    # -- JAX --------------------------------------------------------------------------
    def residual(self, y) -> np.ndarray:
        self._evaluated.add(self._key(y)[1])
        return self.compressed(y)[0] if self.mode == "compressed" else self.residual_full(y)

    def mark_evaluated(self, y) -> None:
        """Declare ``y`` a point whose residual the solver has seen (a restored state)."""
        self._evaluated.add(self._key(y)[1])

    def jax_function(self):
        """``y (P,) -> residuals (out_size,)``, forward-differentiable (custom_jvp): the
        tangent callback takes the whole batch of tangents at once
        (``vmap_method="expand_dims"``), so optimistix's ``jac="fwd"`` reaches Dr.Jit once
        per iterate."""
        P, S = self.P, self.out_size
        shape = jax.ShapeDtypeStruct((S,), jnp.float32)
        eye = np.eye(P, dtype=np.float32)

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
                out = t2 @ self.compressed(y)[1].T
            else:
                JT = self.jacobian_T(y)
                out = JT if (t2.shape[0] == P and np.array_equal(t2, eye)) else t2 @ JT
            return np.asarray(out, dtype=np.float32).reshape(lead + (S,))

        @jax.custom_jvp
        def f(y):
            return jax.pure_callback(self.residual, shape, y)

        @f.defjvp
        def f_jvp(primals, tangents):
            (y,), (ty,) = primals, tangents
            return f(y), jax.pure_callback(tangent_cb, shape, y, ty, vmap_method="expand_dims")

        return f


def lm_gain(model: DrjitModel, y0, tau: float | None = None) -> float:
    """Residual gain g that sets optimistix LM's initial damping.

    ``optimistix.LevenbergMarquardt`` starts with λ = 1 in the units of the residuals
    (it solves (JᵀJ + λI)δ = −Jᵀr) and lowers it only after steps whose actual reduction
    is within 1 % of the predicted one, so its behaviour depends on how the residuals are
    scaled. Multiplying the residuals by ``g = 1/sqrt(τ·mean diag JᵀJ)`` (at the start,
    from the Jacobian the first step needs anyway) makes λ = τ relative to the mean
    curvature: near Gauss–Newton, with the trust region still rejecting bad steps (each
    rejection multiplies λ by 4). The minimiser does not change; the reported loss is
    divided by g²."""
    tau = LM_TAU if tau is None else float(tau)
    _, Jc = model.compressed(y0)
    d = float(np.mean(np.asarray(Jc, np.float64) ** 2) * Jc.shape[0])  # mean diag of JcᵀJc
    if not (np.isfinite(d) and d > 0):
        return 1.0
    return float(1.0 / np.sqrt(tau * d))
