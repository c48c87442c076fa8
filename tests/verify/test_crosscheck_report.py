"""``dvr crosscheck``'s pictures and page: the error and z-score maps carry colour bars,
and ``report.html`` shows the comparison in a browser.

Method: a small crosscheck (16² pixels, 64 samples per pixel in 4 batches, emission mode
on a 24³ analytic volume: seconds; its verdict is not the point here) writes its folder;
the PNG maps must be titled figures with a colour bar (larger than the bare image and
wider than tall), the figure function labels its colour bar, and the page, opened in
headless Chromium (``tests/browser.py``), loads its five embedded pictures with no
console error and no request outside the file, and shows the statistics of
``metrics.json``.
"""

from __future__ import annotations

import json
import re

import numpy as np
from browser import chromium, inspect, problems
from PIL import Image

from dvr.io import scene_from_dict
from dvr.verify.crosscheck import crosscheck, map_figure

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [0.0, 1.0]},
    "transfer": {"points": [0.0, 0.5, 1.0], "absorption": [0.0, 0.1, 0.3],
                 "emission": [[0, 0, 0], [0.1, 0.08, 0.05], [0.3, 0.3, 0.3]]},
    "render": {"width": 16, "height": 16, "step": 0.5},
    "views": {"kind": "orbit", "count": 1, "distance": 1.3, "elevation": 20.0},
}


def test_map_figure_labels_its_colour_bar():
    v = np.linspace(-1, 1, 48).reshape(6, 8)
    v[0, 0] = np.nan
    fig = map_figure(v, "z-score per pixel", "z", vmax=4.0)
    img_ax, bar = fig.axes
    assert img_ax.get_title() == "z-score per pixel" and bar.get_ylabel() == "z"
    assert img_ax.images[0].get_clim() == (-4.0, 4.0)


def test_crosscheck_writes_maps_with_colour_bars_and_a_page(tmp_path):
    out = tmp_path / "xc"
    m = crosscheck(scene_from_dict(SCENE), 64, out, mode="emission", batches=4, supersample=2,
                   step=0.5, progress=False)
    for name in ("error.png", "zscore.png"):
        w, h = Image.open(out / name).size
        assert w > 16 * 4 and w > h, f"{name} is {w}×{h}: a bare 16×16 map without a colour bar?"
    html = (out / "report.html").read_text()
    assert not re.search(r"""(src|href)=["'](?!data:|#)""", html)
    assert html.count('src="data:image/png;base64,') == 5
    with chromium() as browser:
        r = inspect(browser, (out / "report.html").as_uri())
        try:
            assert not problems(r), problems(r)
            assert r["images"] == 5
            text = r["text"]
            assert ("PASSED" in text) == m["passed"] and ("FAILED" in text) != m["passed"]
            for k in ("z_max_abs", "mean_bias", "rmse", "standard error", "z-score"):
                assert k in text, k
            assert f"{m['rmse']:.4g}" in text
        finally:
            r["page"].close()
    assert json.loads((out / "metrics.json").read_text())["spp"] == 64
