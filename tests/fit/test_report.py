"""The run folder's pictures and ``report.html``, looked at as a scientist would.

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
from fit import cli as fit_cli
from fit.html_report import repeat_command, write_html
from fit.report import tf_figure, view_figure, view_png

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
    # self-contained: nothing refers to another file or host
    assert not re.search(r"""(src|href)=["'](?!data:|#)""", html)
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
