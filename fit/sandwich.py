"""Error bars that include model error: spread from the residuals, bias from the prior and the step.

The Laplace posterior of ``fit.evidence.posterior`` assumes independent residuals of one
noise level σ and reads the prior as a belief about the truth. On images another renderer
made (another quadrature step, another box, 8-bit output, Monte Carlo noise that is larger
in bright pixels) the residuals are neither independent nor of one size, and for a truth
the prior happens to fit (a linear TF) its width is spent on nothing. So on other
renderers' targets ``A⁻¹`` is too narrow where the misfit is structured and too wide where
the prior is right.

The fitted knots θ̂ minimise ``½β‖r(θ)‖² + ½α‖Lθ‖²`` (β = 1/σ², α the prior's weight as
in ``fit.evidence``), and their error has two parts, each estimated from the fit:

- **Spread** — the sandwich (Huber 1967; White 1980): with the per-pixel score
  ``u_p = J_pᵀ r_p`` (4R in θ; ``J_p`` the weighted Jacobian rows of pixel p's channels,
  ``r_p`` its weighted residuals) summed over square pixel tiles t of each view,
  ``s_t = Σ_{p ∈ t} u_p``, the *meat* ``B = Σ_t s_t s_tᵀ`` (4R × 4R) and

      V = A⁻¹ (β²·B) A⁻¹,        A = β·H + α·LᵀL,   H = Σ_p J_pᵀ J_p.

  For independent residuals of variance σ², ``E[B] = σ²·H``; a misfit correlated within
  a tile adds its cross terms ``u_p u_{p'}ᵀ``, and noise that varies over the image is
  counted where it is. Tiles are `TILE_DIVISIONS` per image side (at least 2
  pixels): a quadrature or box misfit is correlated over a few pixels, and enough tiles
  remain (256 per view) for a 4R × 4R meat of full rank.
- **Bias** — of the prior, ``b_prior = A⁻¹·α·LᵀL·θ̂`` (how far the curvature penalty holds
  the knots from the data's own answer; 0 for a linear truth), and of the step:
  a misfit that is the same in every tile — the quadrature of dvr's step Δ against
  targets whose renderer integrates more finely — shifts the knots without adding
  spread. The midpoint rule with exact steps is second order, so by Richardson the image
  error of step Δ is ``e ≈ (4/3)·(img_{Δ/2}(θ̂) − img_Δ(θ̂))``, and the knots it moves
  (linearised: the Gauss–Newton step that would absorb it) are ``b_step = A⁻¹·β·Jᵀ(w²·e)``.

- **Bias of the target renderer** — for screenshots of VTK's GPU ray caster
  (``samples = "vtk"`` in the ``"points"`` box: dvr then sums what VTK sums) the step
  has no bias, but VTK's own arithmetic remains (its 8-bit texture weights and tables,
  the colour it cannot emit where κ = 0). Where VTK is installed it renders the training
  views at the fit, and its difference ``e = img_VTK(θ̂) − img_dvr(θ̂)`` enters as the
  step's does, ``b_render = A⁻¹·β·Jᵀ(w²·e)`` (in the ``step_bias`` part). Without VTK
  this part is 0 (and the error bars narrower than they should be).
- **Bias of the knots themselves** — R knots with linear interpolation cannot hold a
  truth that curves between them. Fitted to images, the knots come out near the truth's
  (weighted) L² projection onto the hat functions, whose nodal values differ from the
  truth's own by about ``h²·f''/12`` (linear elements; h the knot spacing), and the
  second difference of the fit measures ``h²·f''``: ``b_knots = |θ̂_{k−1} − 2θ̂_k +
  θ̂_{k+1}|/12`` per quantity (0 at the end knots and for a truth that is linear between
  knots).

Each knot's σ is ``sqrt(diag V + b_prior² + b_step² + b_knots²)``. A knot that no training ray
samples (``problem.observed`` false) gets at least its Laplace width ``sqrt(diag A⁻¹)``:
there the prior alone sets it, and only the prior's width says how little is known.
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["TILE_DIVISIONS", "RICHARDSON", "tile_ids", "score_meat", "fine_step_images", "peer_images",
           "model_error_sigma"]

#: tiles per image side of the clustered sandwich (module docstring)
TILE_DIVISIONS = 16
#: exact − coarse ≈ (fine − coarse)·4/3 for a second-order quadrature halving its step
RICHARDSON = 4.0 / 3.0


def tile_ids(problem, ray_index) -> np.ndarray:
    """Tile number ``(N,)`` int64 of each global ray index (view-major, row-major pixels):
    views × ⌈H/t⌉ × ⌈W/t⌉ tiles of ``t = max(2, round(min(H, W)/TILE_DIVISIONS))`` pixels."""
    idx = np.asarray(ray_index, dtype=np.int64)
    starts = np.cumsum([0] + [c.pixels for c in problem.cameras])
    view = np.searchsorted(starts, idx, side="right") - 1
    out = np.empty(idx.size, dtype=np.int64)
    base = 0
    for v, cam in enumerate(problem.cameras):
        W, H = cam.width, cam.height_px
        t = max(2, int(round(min(H, W) / TILE_DIVISIONS)))
        nx = -(-W // t)
        sel = view == v
        pix = idx[sel] - starts[v]
        out[sel] = base + (pix // W // t) * nx + (pix % W) // t
        base += nx * -(-H // t)
    return out


def fine_step_images(problem, q, k) -> np.ndarray | None:
    """RGBA ``(n_hit, 4)`` of the training rays that hit the box, at half the fit's step
    (the Richardson partner of the module docstring), in the order of the residuals; None
    for ``samples = "vtk"``, whose steps are those of the target renderer by construction
    (there is no finer quadrature the targets could have), and for targets rendered at the
    fit's own step (``FitProblem.target_step``: the inverse crime shares the step's bias)."""
    from .model import SeriesRenderer

    st = problem.settings
    if st.samples != "midpoints" or getattr(problem, "target_step", None) == st.step:
        return None
    vols = getattr(problem, "volumes", None) or [problem.volume]
    vview = getattr(problem, "view_volumes", None) or [0] * len(problem.cameras)
    r = SeriesRenderer(vols, problem.cameras, vview, problem.knots, st.with_(step=st.step / 2.0),
                       keep=np.nonzero(problem.hit)[0], rays=problem.rays)
    return np.asarray(r.render(q, k), np.float64)


def peer_images(problem, q, k) -> np.ndarray | None:
    """RGBA ``(n_hit, 4)`` that VTK's GPU ray caster renders at ``(q (R, 3), κ (R,))`` for
    the training rays that hit the box, in the order of the residuals (the target
    renderer's partner of the module docstring), when the fit models VTK's screenshots
    (``samples = "vtk"``, box ``"points"``, one volume) and VTK is installed; else None.
    Rendered as a screenshot is (``render_vtk(screenshot=True)``: VTK blends over the
    background in its 8-bit framebuffer, which brightens the volume by about 0.1 of an
    8-bit level against the float blend); alpha NaN there: the difference of the
    unknown alpha channel counts 0."""
    from dvr.model import TransferFunction

    st, vol = problem.settings, problem.volume
    if st.samples != "vtk" or vol.box != "points" or len(getattr(problem, "volumes", None) or [vol]) > 1:
        return None
    try:
        from dvr.verify.vtk import render_vtk

        with warnings.catch_warnings():  # colours VTK clamps: part of the difference measured
            warnings.simplefilter("ignore", UserWarning)
            tf = TransferFunction(np.asarray(q, np.float64), np.asarray(k, np.float64))
            shot = bool(np.all(np.asarray(st.background) <= 1.0))
            imgs = render_vtk(vol, tf, problem.cameras, sample_distance=vol.step_length(st.step),
                              background=st.background, screenshot=shot)
    except ImportError:  # dvr.io.VTKMissing: no VTK here
        return None
    flat = np.concatenate([np.asarray(im, np.float64).reshape(-1, 4) for im in imgs])
    return flat[np.nonzero(problem.hit)[0]]


def _scores(Jq, Jk, wr) -> np.ndarray:
    """Per-row scores ``(n, R, 4)`` in θ (q_r, q_g, q_b, κ per knot) of the compact
    Jacobian ``Jq (n, R)``, ``Jk (n, R, 4)`` against ``wr (n, 4)`` (each row's weight
    times what it is contracted with)."""
    u = np.empty(Jq.shape + (4,))
    u[:, :, :3] = np.asarray(Jq, np.float64)[:, :, None] * wr[:, None, :3]
    u[:, :, 3] = np.einsum("nrc,nc->nr", np.asarray(Jk, np.float64), wr)
    return u


def _tile_sum(tile, n_tiles: int, u) -> np.ndarray:
    """``Σ_{p: tile_p = t} u_p`` for every tile t, ``(n_tiles, K)``: one sparse product."""
    from scipy.sparse import csr_matrix

    n = tile.size
    T = csr_matrix((np.ones(n), (tile, np.arange(n))), shape=(n_tiles, n))
    return np.asarray(T @ u)


def score_meat(problem, evaluator, q, k, robust=None, fine=None, peer=None):
    """The meat ``B = Σ_t s_t s_tᵀ`` (4R × 4R float64, θ index 4k + c) at knot values
    ``(q (R, 3), κ (R,))`` from one Jacobian replay of every training block of
    ``evaluator`` ([`fit.model.LocalBlocks`][fit.model.LocalBlocks] or a distributed one: blocks in the
    global order of the hit rays), and the step's score ``Jᵀ(w²·e)`` (4R),
    ``e = RICHARDSON·(fine − img)`` with ``fine`` from [`fine_step_images`][fit.sandwich.fine_step_images],
    plus ``peer − img`` with ``peer`` from [`peer_images`][fit.sandwich.peer_images] (None without
    either): returns ``(B, score)``."""
    R = problem.knots
    rows = np.nonzero(problem.hit)[0]
    _, tiles = np.unique(tile_ids(problem, rows), return_inverse=True)
    S = np.zeros((int(tiles.max()) + 1 if tiles.size else 0, 4 * R))
    g_step = np.zeros(4 * R)
    target = problem.res_target.astype(np.float64)
    weight = problem.res_weight.astype(np.float64)
    off = 0
    for img, Jq, Jk in evaluator.jacobians(q, k):
        n = img.shape[0]
        sl = slice(off, off + n)
        off += n
        w = weight[sl]
        res = (np.asarray(img, np.float64) - target[sl]) * w
        if robust is not None:
            res, d = robust.transform(res)
            w = w * d
        S += _tile_sum(tiles[sl], S.shape[0], _scores(Jq, Jk, w * res).reshape(n, 4 * R))
        if fine is not None or peer is not None:
            e = np.zeros((n, 4))
            if fine is not None:
                e += RICHARDSON * (fine[sl] - np.asarray(img, np.float64))
            if peer is not None:
                e += np.nan_to_num(peer[sl] - np.asarray(img, np.float64), nan=0.0)
            g_step += _scores(Jq, Jk, w * w * e).sum(axis=0).ravel()
    if off != rows.size:
        raise RuntimeError(f"score_meat: the evaluator's blocks hold {off} rays, the problem "
                           f"{rows.size} hit rays")
    return S.T @ S, (g_step if fine is not None or peer is not None else None)


def model_error_sigma(H, meat, LtL, alpha: float, beta: float, theta, step_score=None,
                      observed=None) -> tuple[np.ndarray, dict]:
    """The one-sigma values ``(4R,)`` of the module docstring, and their parts
    ``{"laplace", "spread", "prior_bias", "step_bias", "knot_bias"}`` (each ``(4R,)``,
    θ laid out knot by knot, ``(q_R, q_G, q_B, κ)`` each). ``theta``: θ̂
    (4R); ``step_score``: the second output of [`score_meat`][fit.sandwich.score_meat], or None; ``observed``:
    ``(R,)`` bool, the knots some training ray samples (None: all). Pseudo-inverse, so
    directions neither the data nor the prior see stay 0 (the caller marks them
    infinite)."""
    A = beta * H + alpha * LtL
    Ai = np.linalg.pinv(A, hermitian=True)
    th = np.asarray(theta, np.float64).ravel()
    R = th.size // 4
    knots = np.zeros((R, 4))
    if R >= 3:
        t4 = th.reshape(R, 4)
        knots[1:-1] = np.abs(t4[:-2] - 2.0 * t4[1:-1] + t4[2:]) / 12.0
    parts = {"laplace": np.sqrt(np.maximum(np.diag(Ai), 0.0)),
             "knot_bias": knots.ravel(),
             "spread": np.sqrt(np.maximum(np.diag(Ai @ (beta * beta * meat) @ Ai), 0.0)),
             "prior_bias": np.abs(Ai @ (alpha * (LtL @ th))),
             "step_bias": (np.zeros_like(th) if step_score is None
                           else np.abs(Ai @ (beta * np.asarray(step_score, np.float64))))}
    sd = np.sqrt(parts["spread"] ** 2 + parts["prior_bias"] ** 2 + parts["step_bias"] ** 2
                 + parts["knot_bias"] ** 2)
    if observed is not None:
        unseen = np.repeat(~np.asarray(observed, bool), 4)
        sd[unseen] = np.maximum(sd[unseen], parts["laplace"][unseen])
    return sd, parts
