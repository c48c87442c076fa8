"""The run folder's pictures and ``report.html``, looked at as a scientist would.

The verdict is checked against independent numbers: the zero level of "indistinguishable
from 0" by rendering the tiny scene with a knot moved by that level (no pixel may move by
more than σ), the band calibration by counting the truth's σ-distances by hand, and the
page's sentences on three run shapes — a synthetic inverse crime that stalls with λ at its
floor (the main job's shape, at 24² px), a ``--targets`` run and a run of one training
view without held-out views.

Method: the pictures are checked through the matplotlib figures that make them (panel
titles, colour bars and their labels, the ±1σ bands as filled areas) and the PNG sizes;
the page is made by a real (tiny, 3-iteration) ``dvr fit`` run, refreshed by
``--resume``, rebuilt by ``dvr report`` — also from a run folder of an older version
that lacks most keys — and opened in headless Chromium (``tests/browser.py``): every
image loads, no console error, no request leaves the file, and a click on the PSNR
header sorts the views by PSNR.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from browser import chromium, inspect, problems

from dvr.cli import main as dvr_main
from dvr import TransferFunction
from fit import cli as fit_cli
from fit.evidence import LAM_RANGE
from fit.html_report import STATUS_MEANING, repeat_command, target_source, verdict, write_html
from fit.report import (box_diagonal, calibration, fmt_psnr, fmt_ssim, knot_classes, tf_figure,
                        view_figure, view_png, zero_levels)

from conftest import R


def _images(rng, h=20, w=24):
    t = rng.uniform(0, 1, (h, w, 4))
    f = t.copy()
    f[..., :3] += rng.normal(0, 1e-3, (h, w, 3))
    f[:4, :4, :3] = t[:4, :4, :3]  # exact pixels: the log error's floor, not -inf
    return t, f


def test_view_figure_has_titled_panels_and_colour_bars():
    t, f = _images(np.random.default_rng(0))
    fig = view_figure(t, f, "training view 0")
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles[:2] == ["target", "fit"]
    assert "error" in titles[2] and "fit − target" in titles[2]
    assert "log" in titles[3]
    bars = [ax for ax in fig.axes if ax.get_ylabel()]
    assert len(bars) == 2, "a colour bar for the signed and for the log error"
    assert all("error" in ax.get_ylabel() for ax in bars)
    lo, hi = fig.axes[3].images[0].get_clim()
    assert hi - lo == 6 and np.isfinite(lo)
    png = view_png(t, f, "x")
    from PIL import Image
    import io

    w, h = Image.open(io.BytesIO(png)).size
    assert w > 900 and h > 200, (w, h)  # a titled figure, not a bare 3W-pixel strip


def test_tf_figure_draws_uncertainty_bands(problem):
    tf = problem.true_tf
    def panels(fig):  # the q and κ axes (not the histograms' twins)
        q = [ax for ax in fig.axes if ax.get_ylabel().startswith("emission")]
        k = [ax for ax in fig.axes if ax.get_ylabel().startswith("absorption")]
        assert len(q) == len(k) == 1
        return q[0], k[0]

    plain = tf_figure(problem, tf, tf)
    assert all(len(ax.collections) == 0 for ax in panels(plain)), "bands without an uncertainty"
    sig = np.full(R, 0.01)
    ident = np.ones(R, bool)
    ident[[2, 3, 6]] = False
    unc = {"absorption": sig, "emission": np.tile(sig[:, None], 3), "identifiable": ident,
           "method": "synthetic"}
    fig = tf_figure(problem, tf, tf, uncertainty=unc)
    q_ax, k_ax = panels(fig)
    assert len(q_ax.collections) == 3 and len(k_ax.collections) == 1  # one band per curve
    marks = [ln for ln in k_ax.get_lines() if ln.get_marker() == "x"]
    assert len(marks) == 1 and len(marks[0].get_xdata()) == 3  # the knots not identifiable
    labels = [t.get_text() for t in q_ax.get_legend().get_texts()]
    assert "±1σ q_R" in labels and any("not identifiable: knots 2–3, 6" in x for x in labels)
    # the JSON form (lists, None for an unbounded σ) is drawn as well
    js = {"absorption": [None] + [0.01] * (R - 1), "emission": [[0.01] * 3] * R,
          "identifiable": ident.tolist()}
    assert len(panels(tf_figure(problem, tf, uncertainty=js))[1].collections) == 1
    with pytest.raises(ValueError, match=r"plot_tf\(\): parameter 'uncertainty'"):
        tf_figure(problem, tf, uncertainty={"absorption": sig[:3], "emission": np.zeros((3, 3))})


def test_repeat_command():
    cmd = repeat_command({"scene": "a b.toml", "out": "r", "knots": 8, "resume": False,
                          "no_progress": True, "rtol": None})
    assert cmd == "dvr fit 'a b.toml' --out r --knots 8 --no-progress"


def test_fit_writes_a_report_that_opens_in_a_browser(tmp_path, cli_args, scene_file, capsys):
    out = tmp_path / "run"
    assert fit_cli.run(cli_args(scene_file, out, heldout=2, max_steps=2)) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    page = out / "report.html"
    assert lines[-1] == str(page) and lines[-2] == str(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["cli_options"]["max_steps"] == 2 and isinstance(m["argv"], list)
    assert len(m["per_view"]["train"]) == 4 and len(m["per_view"]["heldout"]) == 2
    first = page.read_text()
    # --resume refreshes the page
    assert fit_cli.run(cli_args(scene_file, out, heldout=2, max_steps=3, resume=True)) == 0
    html = page.read_text()
    assert html != first and "--resume" in html
    assert len(m["trace"]) == 2 and json.loads((out / "metrics.json").read_text())["iterations"] == 3
    # self-contained: nothing refers to another file or host but the run folder's own files
    assert not re.search(r"""(src|href)=["'](?!data:|#|transfer\.toml"|metrics\.json")""", html)
    assert html.count('src="data:image/png;base64,') == 2 + 6
    assert len(html) < 2_000_000
    with chromium() as browser:
        r = inspect(browser, page.as_uri())
        p = r["page"]
        assert not problems(r), problems(r)
        assert r["images"] == 8
        for word in ("lm", "PSNR", "TF error", "dvr fit", "views"):
            assert word in r["text"]
        col = p.evaluate("() => Array.from(document.querySelectorAll('table.views th'))"
                         ".findIndex(th => th.textContent.startsWith('PSNR'))")
        get = ("c => Array.from(document.querySelectorAll('table.views tbody tr'))"
               ".map(r => parseFloat(r.cells[c].textContent))")
        p.click("table.views th:has-text('PSNR')")
        up = p.evaluate(get, col)
        assert up == sorted(up) and len(up) == 6
        p.click("table.views th:has-text('PSNR')")
        assert p.evaluate(get, col) == sorted(up, reverse=True)
        p.close()


def test_dvr_report_rebuilds_an_old_run_folder(tmp_path, capsys):
    old = tmp_path / "old"
    (old / "views").mkdir(parents=True)
    # an older version's folder: a few keys, one bare strip image, no plots
    (old / "metrics.json").write_text(json.dumps({"solver": "lm", "iterations": 4,
                                                  "train": {"psnr": 41.5}, "tf_error": None}))
    from PIL import Image

    Image.new("RGB", (3 * 16 + 4, 16), (40, 40, 40)).save(old / "views" / "train_000.png")
    assert dvr_main(["report", str(old)]) == 0
    assert capsys.readouterr().out.strip() == str(old / "report.html")
    html = (old / "report.html").read_text()
    assert "41.50" in html and "fit_tf.png is missing" in html and "older version" in html
    assert html.count("data:image/png") == 1
    # bad input: exit status 2 and a message naming the flag, no traceback
    assert dvr_main(["report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "dvr report: error:" in err and "run_dir" in err and "Traceback" not in err
    # a run with an uncertainty estimate lists the knots that are not identifiable
    (old / "metrics.json").write_text(json.dumps({"uncertainty": {
        "absorption": [0.1, None, 0.2], "emission": [[0.1] * 3] * 3,
        "identifiable": [True, False, False], "method": "laplace"}}))
    html = write_html(old).read_text()
    assert re.search(r"not identifiable</td><td>1–2</td>", html) and "laplace" in html
    (old / "metrics.json").write_text("{not json")
    with pytest.raises(ValueError, match="valid JSON"):
        write_html(old)


def test_psnr_and_ssim_have_one_format():
    assert fmt_psnr(29.657) == "29.66 dB" and fmt_psnr("inf") == "∞ dB" and fmt_psnr(None) == "—"
    assert fmt_ssim(0.951296) == "0.9513" and fmt_ssim(0.95168) == "0.9517"
    assert fmt_ssim(1 - 3.2e-9) == "1 − 3.2e-09" and fmt_ssim(1.0) == "1.0000"


def test_zero_level_moves_no_pixel_by_more_than_the_noise(problem):
    """The docstring's bound, checked by rendering: one knot's κ (or q) raised by its
    zero level moves no pixel by more than σ (RGB over the peak, alpha absolute); ten
    times the level on every knot does move some pixel by more than σ (not vacuous)."""
    sigma, tf = 1e-3, problem.true_tf
    D = box_diagonal(problem.volume)
    assert D == pytest.approx(np.linalg.norm(np.array(problem.volume.data.shape[::-1])
                                             * np.array(problem.volume.spacing)))
    lev = zero_levels(sigma, problem.peak, D)
    assert lev == {"kappa": pytest.approx(sigma / D), "q": pytest.approx(sigma * problem.peak / D)}
    base = problem.render_views(tf, problem.cameras).astype(np.float64)

    def moved(dk, dq):
        im = problem.render_views(TransferFunction(tf.emission + dq, tf.absorption + dk), problem.cameras).astype(np.float64)
        d = np.abs(im - base)
        return max(float(d[..., :3].max()) / problem.peak, float(d[..., 3].max()))

    R = tf.knots
    for k in (1, 4, 6):
        one = np.zeros(R)
        one[k] = 1.0
        assert moved(lev["kappa"] * one, 0 * one[:, None]) <= sigma
        assert moved(0 * one, lev["q"] * np.tile(one[:, None], 3)) <= sigma
    assert moved(np.full(R, 10 * lev["kappa"]), np.zeros((R, 3))) > sigma


def test_knot_classes_and_calibration():
    lev = {"kappa": 1e-3, "q": 2e-3}
    theta = np.array([[0, 0, 0, 1e-12],          # air: ≈ 0, σ tiny
                      [0.5, 0.5, 0.5, 0.2],      # well determined
                      [0.5, 0.5, 0.5, 0.2],      # κ's σ exceeds it: unknown
                      [1e-4, 1e-4, 1e-4, 0.3]])  # q ≈ 0 with a σ above the level: unknown
    unc = {"emission": np.array([[2e-9] * 3, [0.01] * 3, [0.01] * 3, [5e-3] * 3]),
           "absorption": np.array([2e-9, 0.01, 0.5, 0.01])}
    kc = knot_classes(theta, unc, lev)
    assert kc["zero_absorption"].tolist() == [True, False, False, False]
    assert kc["zero_emission"].all(axis=1).tolist() == [True, False, False, False]
    assert kc["unknown"].tolist() == [False, False, True, True]
    unc["absorption"][0] = np.inf  # unbounded: never "≈ 0"
    assert knot_classes(theta, unc, lev)["unknown"][0]
    c = calibration([0.2, 0.9, 1.5, 2.5])
    assert (c["within_1sigma"], c["within_2sigma"], c["values"]) == (0.5, 0.75, 4)
    assert calibration([]) is None


def _tiny_metrics(**kw):
    m = {"solver": "lm", "status": "stalled", "message": "", "train": {"psnr": 100.0, "ssim": 1.0, "views": 4},
         "heldout": None, "options": {"patience": 10, "stall_rtol": 1e-3}, "problem": {"knots": 8, "smoothness": "auto"},
         "value_range": [0.0, 4095.0], "evidence": {"lam": LAM_RANGE[0]}, "scene": "s.toml", "targets": None,
         "cli_options": {"target_renderer": "dvr", "target_noise": 0.0},
         "tf_error": {"kappa": 1e-3, "q": 2e-3, "worst_knot": {"kappa": 0.013, "kappa_knot": 2, "q": 0.004,
                                                               "q_knot": 5, "knots_counted": 6}}}
    m.update(kw)
    return m


def test_verdict_in_sentences():
    lines = verdict(_tiny_metrics())
    assert lines[0].startswith("Synthetic inverse crime") and "ended stalled (the normal end)" in lines[0]
    assert "no held-out views" in lines[0] and "λ at a limit" in lines[0]
    assert any("AT THE FLOOR" in x for x in lines) and any("not checked" in x for x in lines[1:]) is False
    assert "Worst identifiable knot: κ at knot 2 (s = 0.286, raw value 1170) is off by 1.3 % of the truth's RMS" in lines[-1]
    # every status has a non-empty meaning; a λ inside its range and a fixed one are not flagged
    for st in STATUS_MEANING:
        assert len(verdict(_tiny_metrics(status=st))[2]) > len(f"Ended {st}: ") + 20
    assert "λ at a limit" not in verdict(_tiny_metrics(evidence={"lam": 1e-4}))[0]
    assert "fixed by --smoothness" in verdict(_tiny_metrics(problem={"knots": 8, "smoothness": 1e-3},
                                                            evidence={"lam": 1e-3}))[3]
    assert target_source(_tiny_metrics(cli_options={"target_renderer": "reference"}))[0] == "reference"
    kind, text = target_source(_tiny_metrics(targets="shots", tf_error=None))
    assert kind == "user targets" and "shots" in text
    assert target_source({"solver": "lm"})[0] == "unknown"
    assert "noise σ = 0.01" in target_source(_tiny_metrics(cli_options={"target_renderer": "dvr",
                                                                         "target_noise": 0.01}))[1]


def test_tf_figure_has_sigma_panels_and_a_raw_value_axis(problem):
    import dataclasses
    import types

    vol = dataclasses.replace(problem.volume, value_range=(0.0, 4095.0))
    prob = types.SimpleNamespace(knots=R, hist_edges=problem.hist_edges, hist_counts=problem.hist_counts,
                                 observed=problem.observed, free=problem.free, volume=vol)
    sig = np.full(R, 1e-6)
    unc = {"absorption": sig, "emission": np.tile(sig[:, None], 3), "identifiable": np.ones(R, bool),
           "zero_level": {"kappa": 1e-5, "q": 1e-5}}
    fig = tf_figure(prob, problem.true_tf, uncertainty=unc)
    fig.canvas.draw()
    sig_axes = [ax for ax in fig.axes if ax.get_ylabel().startswith("one-sigma")]
    assert len(sig_axes) == 2 and all(ax.get_yscale() == "log" for ax in sig_axes)
    ys = np.concatenate([ln.get_ydata() for ln in sig_axes[1].get_lines()])
    assert np.allclose(ys[ys != 1e-5], 1e-6)  # σ κ per knot, and the zero level line
    tops = [c for ax in fig.axes for c in ax.child_axes if "raw data value" in c.get_xlabel()]
    assert len(tops) == 2 and tops[0].get_xlim() == pytest.approx((0.0, 4095.0))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three real run folders of the tiny scene: ``synthetic`` (an inverse crime run to its
    stall: λ at its floor, as in the main job), ``targets`` (``--targets`` of the synthetic
    run's target EXRs) and ``single`` (one Fibonacci view, no held-out views)."""
    import argparse

    from conftest import write_scene

    tmp = tmp_path_factory.mktemp("runs")
    scene = write_scene(tmp)

    def run(name, *flags):
        p = argparse.ArgumentParser()
        fit_cli.add_arguments(p)
        argv = [str(scene), "--out", str(tmp / name), "--knots", str(R), "--no-progress", *flags]
        assert fit_cli.run(p.parse_args(argv)) == 0
        return tmp / name

    out = {"synthetic": run("synthetic", "--heldout", "1", "--max-steps", "80")}
    out["targets"] = run("targets", "--targets", str(out["synthetic"] / "targets"), "--max-steps", "3")
    out["single"] = run("single", "--views", "fibonacci", "--n-views", "1", "--heldout", "0",
                        "--max-steps", "3")
    return out


def _page(browser, run):
    r = inspect(browser, (run / "report.html").as_uri())
    assert not problems(r), problems(r)
    p = r["page"]
    r["verdict"] = p.inner_text("#verdict p.verdict")
    r["links"] = p.evaluate("() => Array.from(document.querySelectorAll('#verdict a')).map(a => a.href)")
    r["pre"] = p.inner_text("#verdict pre")
    r["row"] = lambda label: p.evaluate(
        "l => { const r = Array.from(document.querySelectorAll('table.headline tr'))"
        ".find(r => r.cells[0].textContent === l); return r ? [r.cells[1].textContent, r.cells[2].textContent] : null }",
        label)
    return r


def test_report_verdict_in_a_browser(runs):
    from pathlib import Path

    ms = {k: json.loads((d / "metrics.json").read_text()) for k, d in runs.items()}
    m = ms["synthetic"]
    assert m["status"] == "stalled" and m["evidence"]["lam"] == pytest.approx(LAM_RANGE[0])
    with chromium() as browser:
        # the synthetic inverse crime
        r = _page(browser, runs["synthetic"])
        v = r["verdict"]
        assert v.startswith("Synthetic inverse crime") and "ended stalled (the normal end)" in v
        assert "λ at a limit of its range" in v
        c = m["calibration"]
        assert f"bands cover the truth at {100 * c['within_1sigma']:.0f} % of knot values" in v
        assert "AT THE FLOOR" in r["text"] and "normal end of a float32 fit" in r["text"]
        status = r["row"]("status")
        assert status[0] == "stalled" and len(status[1]) > 40
        w = m["tf_error"]["worst_knot"]
        assert f"κ at knot {w['kappa_knot']} (s = {w['kappa_knot'] / (R - 1):.3f}" in r["text"]
        assert '"knots_counted"' not in r["row"]("TF error κ / q")[1]  # a sentence, not JSON
        # κ ≈ 0 at the air knot 0: indistinguishable from 0, not "not identifiable"
        zero = r["row"]("indistinguishable from 0")
        assert zero[0].startswith("κ: 0") and m["uncertainty"]["zero_absorption"][0]
        assert "0" not in r["row"]("not identifiable")[0].split(",")
        # links to the run's files, and the next command
        assert sorted(Path(u.removeprefix("file://")).name for u in r["links"]) == ["metrics.json", "transfer.toml"]
        assert all(Path(u.removeprefix("file://")).is_file() for u in r["links"])
        assert r["pre"].startswith("dvr render ") and f"--transfer {runs['synthetic']}/transfer.toml" in r["pre"]
        # one SSIM format everywhere, λ not α
        p = r["page"]
        shown = [p.evaluate("() => Array.from(document.querySelectorAll('table.headline tr'))"
                            ".filter(r => r.cells[0].textContent.includes('SSIM'))"
                            ".map(r => r.cells[1].textContent.split(' / ')[1])"),
                 p.evaluate("() => { const t = document.querySelector('table.views');"
                            " const c = Array.from(t.querySelectorAll('th')).findIndex(h => h.textContent.startsWith('SSIM'));"
                            " return Array.from(t.querySelectorAll('tbody tr')).map(r => r.cells[c].textContent) }")]
        assert shown[0] == [fmt_ssim(m["train"]["ssim"]), fmt_ssim(m["heldout"]["ssim"])]
        assert shown[1] == [fmt_ssim(v["ssim"]) for k in ("train", "heldout") for v in m["per_view"][k]]
        for sec in ("#verdict", "#summary", "#plots"):  # the prior weight is λ everywhere
            assert "α" not in p.inner_text(sec) and "λ" in p.inner_text("#verdict"), sec
        assert "held-out PSNR" in r["text"]
        r["page"].close()
        # --targets: no truth
        r = _page(browser, runs["targets"])
        assert r["verdict"].startswith("User targets (no known truth)") and "TF error" not in r["verdict"]
        assert "±1σ bands not checked: no known truth" in r["text"]
        assert "2 training views" in r["text"] and "2 held-out views" in r["text"]
        r["page"].close()
        # one training view, no held-out views
        r = _page(browser, runs["single"])
        assert "no held-out views" in r["verdict"]
        assert "held-out PSNR" not in r["text"] and "1 training view;" in r["text"]
        assert "1 training views" not in r["text"]
        assert "Loss (log scale) against solver time (no held-out views)" in r["text"]
        r["page"].close()
