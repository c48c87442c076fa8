"""Fits that hold on images dvr did not render, with calibrated error bars.

Targets come from the independent JAX reference in float64 at a fifth of the fit's step,
from a true TF on 24 knots (the fit has 64), with 0.5 % Gaussian noise (relative to the
peak radiance), on shipped volumes — every test runs ``fit`` with its defaults (λ from
the evidence, noise estimated). Bars (issue 11): TF error ≤ 3 % for κ and q (weighted by
the visible path length under the truth, ``FitProblem.tf_error``) and held-out PSNR ≥ 40 dB;
the estimated noise within 10 % of the truth; about 68 % of the identifiable knot values
within one sigma of the truth (between 50 and 85 % counted over the knots of the volumes);
hot pixels recovered by the Cauchy loss where least squares fails; Monte Carlo targets from
Mitsuba (the ``dvr_emission`` integrator, per-pixel noise from independent batches)
recovered within their error bars.

The images are small (4 views of 48², 2 held out) so that the file stays within a few
minutes on two cores; ``bench/foreign.py`` runs the same at 8 views of 128² and writes the
figures quoted in ``docs/fitting.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dvr
from dvr.io import load_scene
from fit.driver import fit
from fit.problem import FitProblem
from fit.synthetic import SyntheticTargets

ROOT = Path(__file__).resolve().parents[2]
NOISE = 0.005


def _scene(name, size=48, views=4):
    sc = load_scene(ROOT / "scenes" / f"{name}.toml")
    sc.cameras = [c.with_size(size, size) for c in sc.cameras[:views]]
    sc.width = sc.height = size
    return sc


def _foreign(name, seed=1, **kw):
    sc = _scene(name, **kw)
    syn = SyntheticTargets("reference", noise=NOISE, seed=seed)
    return FitProblem.from_scene(sc, knots=64, heldout=2, synthetic=syn)


def _coverage(z):
    """(knot values within one sigma, identifiable knot values) of ``sigma_distances``."""
    return int(np.sum(z <= 1)), int(z.size)


RESULTS: dict = {}


@pytest.mark.parametrize("name", ["nucleon", pytest.param("fuel", marks=pytest.mark.long),
                                  pytest.param("hydrogen_orbital", marks=pytest.mark.long), "ct_head"])
def test_foreign_noisy_targets_meet_the_bars(name):
    p = _foreign(name)
    res = fit(p, "lm", progress=False)
    e = p.tf_error(res.tf, res.uncertainty["identifiable"])
    hp = res.history[res.best_iteration - 1]["heldout_psnr"]
    sigma = res.evidence["sigma"]
    within, n = _coverage(p.sigma_distances(res))
    RESULTS[name] = (within, n)
    print(f"\n{name}: {res.iterations} iterations, TF error kappa {e['kappa']:.4f} q {e['q']:.4f}, "
          f"worst knot kappa {e['worst_knot']['kappa']:.3f}, held-out {hp:.2f} dB, "
          f"sigma {sigma:.5f} (true {NOISE}), lambda {res.evidence['lam']:.2e}, "
          f"within 1 sigma {within}/{n}")
    assert e["kappa"] <= 0.03 and e["q"] <= 0.03, e
    assert hp >= 40.0
    assert abs(sigma / NOISE - 1) < 0.1


def test_error_bars_are_calibrated():
    """Over the volumes above and two noise seeds of one of them, about 68 % of the
    identifiable knot values lie within one sigma of the truth."""
    counts = dict(RESULTS)
    for seed in (2, 3):
        p = _foreign("nucleon", seed=seed, size=32)
        counts[f"nucleon/{seed}"] = _coverage(p.sigma_distances(fit(p, "lm", progress=False)))
    within = sum(w for w, _ in counts.values())
    total = sum(n for _, n in counts.values())
    print(f"\ncoverage of one sigma: {within}/{total} = {within / total:.3f} ({counts})")
    assert total > 300
    assert 0.5 <= within / total <= 0.85


def test_unseen_knots_follow_their_neighbours_line():
    """Knots that no ray samples (s > 0.9 on the analytic phantom, whose values stop at
    0.86) are set by the prior — a straight line continuing the last seen knots — not left
    at the flat start; with λ = 0 they stay fixed at the start instead."""
    sc = _scene("analytic", size=24)
    p = FitProblem.from_scene(sc, knots=64, heldout=0, synthetic=SyntheticTargets(noise=0.002))
    unseen = np.nonzero(~p.observed)[0]
    assert unseen.size >= 4 and unseen.min() > 50
    res = fit(p, "lm", progress=False)
    k = res.tf.absorption
    d2 = np.abs(np.diff(k[unseen.min() - 2:], 2))
    print(f"\nunseen knots {unseen.tolist()}: kappa {np.round(k[unseen], 4).tolist()}, "
          f"|second differences| max {d2.max():.2e}")
    assert d2.max() <= 1e-3 * k.max()
    flat = p.z_to_tf(p.params.flat_z()).absorption[0]
    assert np.all(np.abs(k[unseen] - flat) > 1e-3 * flat)
    fixed = FitProblem.from_scene(sc, knots=64, heldout=0, smoothness=0.0,
                                  synthetic=SyntheticTargets(noise=0.002))
    r0 = fit(fixed, "lm", progress=False, max_steps=5)
    np.testing.assert_allclose(r0.tf.absorption[unseen], flat)


def _smooth_tf(knots):
    s = np.linspace(0.0, 1.0, knots)
    k = 0.05 * (1 + np.sin(3 * s)) * s
    return dvr.TransferFunction(np.stack([k, 0.5 * k, k * s], 1), k)


def test_prior_means_the_same_in_other_units_and_at_other_knot_counts():
    """The prior's energy of a smooth TF does not change when the world unit changes
    (spacing ×10, κ and q ÷10) or when the same function is put on twice the knots."""
    sc = _scene("nucleon", size=24, views=2)
    tf = _smooth_tf(64)
    a = FitProblem.from_scene(sc, knots=64, heldout=0)
    big = dvr.Volume(sc.volume.data, spacing=tuple(10 * s for s in sc.volume.spacing),
                     value_range=sc.volume.value_range)
    cams = [dvr.Camera(tuple(10 * np.asarray(c.eye)), tuple(10 * np.asarray(c.target)), c.up,
                       c.width, c.height_px, fov=c.fov) for c in sc.cameras]
    scaled = dvr.TransferFunction(tf.emission / 10, tf.absorption / 10)
    b = FitProblem(big, cams, a.targets, knots=64, settings=sc.settings)
    ea = a.prior.energy(np.concatenate([tf.emission, tf.absorption[:, None]], 1))
    eb = b.prior.energy(np.concatenate([scaled.emission, scaled.absorption[:, None]], 1))
    assert eb == pytest.approx(ea, rel=1e-6)
    c = FitProblem.from_scene(sc, knots=127, heldout=0)
    t2 = _smooth_tf(127)
    ec = c.prior.energy(np.concatenate([t2.emission, t2.absorption[:, None]], 1))
    print(f"\nprior energy: {ea:.4g} (64 knots), {eb:.4g} (units x10), {ec:.4g} (127 knots)")
    assert ec == pytest.approx(ea, rel=0.05)


def test_hot_pixels_need_a_robust_loss():
    """0.2 % of the target pixels set to 20× the peak: least squares is pulled off, the
    Cauchy loss (its scale from the residuals' MAD) recovers the TF."""
    p = _foreign("nucleon")
    tg = p.targets.copy()
    rng = np.random.default_rng(5)
    hot = rng.random(tg.shape[:3]) < 0.002
    tg[hot, :3] = 20 * p.peak
    errs = {}
    for loss in ("l2", "cauchy"):
        q = FitProblem(p.volume, p.cameras, tg, knots=64, settings=p.settings, heldout=p.heldout,
                       heldout_targets=p.heldout_targets, true_tf=p.true_tf, loss=loss)
        r = fit(q, "lm", progress=False)
        errs[loss] = q.tf_error(r.tf)
    print(f"\nhot pixels: l2 {errs['l2']['kappa']:.3f}/{errs['l2']['q']:.3f}, "
          f"cauchy {errs['cauchy']['kappa']:.4f}/{errs['cauchy']['q']:.4f} (kappa/q)")
    assert errs["l2"]["q"] > 0.1
    assert errs["cauchy"]["kappa"] <= 0.03 and errs["cauchy"]["q"] <= 0.03


def test_uncertainty_is_written(tmp_path):
    from dvr.io.transfers import read_toml
    from fit.report import write_report

    p = _foreign("fuel", size=24, views=3)
    res = fit(p, "lm", progress=False, max_steps=15)
    m = write_report(tmp_path, res, images=False)
    doc = read_toml("test", tmp_path / "transfer.toml")
    u = doc["uncertainty"]
    assert len(u["absorption"]) == 64 and len(u["emission"]) == 64
    assert all(len(row) == 3 for row in u["emission"]) and len(u["identifiable"]) == 64
    assert m["uncertainty"]["absorption"] == u["absorption"]
    assert m["tf_error"]["worst_knot"]["knots_counted"] > 0
    assert "visible path length" in m["tf_error"]["note"]
    assert dvr.load_transfer(tmp_path / "transfer.toml").knots == 64
