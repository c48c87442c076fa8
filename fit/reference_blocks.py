"""The ray blocks of a fit rendered by the pure-JAX reference: LM-JAX's block evaluator.

`ReferenceBlocks` has the three methods of [`fit.model.LocalBlocks`][fit.model.LocalBlocks]
(``normal_blocks``, ``images``, ``jacobians``), so [`fit.model.DrjitModel`][fit.model.DrjitModel] builds
the same compressed normal equations from it and LM-JAX runs the same linear algebra as
LM on Dr.Jit — the comparison of the two measures the renderers alone.

A block's Jacobian is one ``jax.jacfwd`` of ``dvr.verify.reference.render_rays`` over
2R tangents: R along the first emission channel (∂RGB_c/∂q_{k,c} is the same for every
channel c, the compact ``Jq`` of ``DrjitRenderer.jacobian``) and R along κ. The hit
rays are cut into blocks of ``block_rays`` (the last one padded with copies of the first
ray, whose results are dropped), so that one compiled function serves every block; its
compilation is timed (``compile_s``) and reported apart from the solver's time.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .blas import blas_threads
from .model import NormalBlocks

__all__ = ["ReferenceBlocks", "REFERENCE_BLOCK_RAYS"]

#: rays per block of the reference (bounds jacfwd's 2R tangents × rays × steps)
REFERENCE_BLOCK_RAYS = 4096


class ReferenceBlocks:
    """The problem's hit training rays in blocks of ``block_rays``, rendered by the JAX
    reference (module docstring). ``compile_s``: seconds spent compiling (at
    construction: the image and the Jacobian functions)."""

    def __init__(self, problem, block_rays: int = REFERENCE_BLOCK_RAYS):
        from dvr.verify import reference

        rays, h, st, vol = problem.rays, problem.hit, problem.settings, problem.volume
        n = int(np.count_nonzero(h))
        nb = max(1, -(-n // block_rays))
        pad = nb * block_rays - n

        def padded(a):
            a = np.asarray(a)[h]
            return np.concatenate([a, np.repeat(a[:1], pad, axis=0)]) if pad else a

        self.n, self.block_rays, self.n_blocks = n, block_rays, nb
        self.o = jnp.asarray(padded(rays.origins), jnp.float32).reshape(nb, block_rays, 3)
        self.d = jnp.asarray(padded(rays.directions), jnp.float32).reshape(nb, block_rays, 3)
        jitter = st.jitter_seed is not None
        xi = padded(rays.xi) if jitter else np.zeros(nb * block_rays)
        self.xi = jnp.asarray(xi, jnp.float32).reshape(nb, block_rays)
        self.target = problem.res_target.astype(np.float64)
        self.weight = problem.res_weight.astype(np.float64)
        grid = jnp.asarray(problem.volume.normalized())
        R = problem.knots

        def render(q, k, o, d, xi):
            return reference.render_rays(grid, q, k, o, d, spacing=vol.spacing,
                                         origin=vol.origin, box=vol.box, samples=st.samples,
                                         step_length=problem.step_length,
                                         background=st.background,
                                         jitter=xi if jitter else None,
                                         early_termination=st.early_termination)

        def jac(q, k, o, d, xi):
            def of(u):  # u = (q_{:,0}, κ): 2R unknowns
                return render(q.at[:, 0].set(u[:R]), u[R:], o, d, xi)

            u = jnp.concatenate([q[:, 0], k])
            J = jax.jacfwd(of)(u)  # (n, 4, 2R)
            return of(u), J[:, 0, :R], jnp.transpose(J[:, :, R:], (0, 2, 1))

        t0 = time.perf_counter()
        q0 = jnp.zeros((R, 3), jnp.float32)
        k0 = jnp.zeros(R, jnp.float32)
        args = (q0, k0, self.o[0], self.d[0], self.xi[0])
        self._render = jax.jit(render).lower(*args).compile()
        self._jac = jax.jit(jac).lower(*args).compile()
        self.compile_s = time.perf_counter() - t0

    def _spans(self):
        for b in range(self.n_blocks):
            a = b * self.block_rays
            yield b, a, min(a + self.block_rays, self.n) - a

    def jacobians(self, q, k) -> list[tuple]:
        """Every block's ``(img (n, 4), Jq (n, R), Jk (n, R, 4))``, NumPy, in block order."""
        q, k = jnp.asarray(q, jnp.float32), jnp.asarray(k, jnp.float32)
        out = []
        for b, _, m in self._spans():
            img, Jq, Jk = self._jac(q, k, self.o[b], self.d[b], self.xi[b])
            out.append((np.asarray(img)[:m], np.asarray(Jq)[:m], np.asarray(Jk)[:m]))
        return out

    def normal_blocks(self, q, k, robust=None) -> list[NormalBlocks]:
        """One [`fit.model.NormalBlocks`][fit.model.NormalBlocks] per block at ``(q, κ)``, in block order."""
        with blas_threads(1):
            return [NormalBlocks.of(img, Jq, Jk, self.target[a:a + m], self.weight[a:a + m],
                                    robust)
                    for (img, Jq, Jk), (_, a, m) in zip(self.jacobians(q, k), self._spans())]

    def images(self, q, k) -> np.ndarray:
        """RGBA ``(n, 4)`` of the hit rays."""
        q, k = jnp.asarray(q, jnp.float32), jnp.asarray(k, jnp.float32)
        return np.concatenate([np.asarray(self._render(q, k, self.o[b], self.d[b], self.xi[b]))[:m]
                               for b, _, m in self._spans()])
