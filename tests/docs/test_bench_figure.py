"""``docs/img/bench_speed.png`` (``docs/figures/make.py``, part ``bench``) does not stack
bars on a log axis.

Method: the figure function is called on the shipped ``docs/generated/bench/render.json``;
on every logarithmic axis each bar must start at the axis (no bar's base is another bar's
end: a stacked bar on a log axis misstates its top part), and the forward and backward
times must each have a bar whose length is that time.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _make():
    spec = importlib.util.spec_from_file_location("dvr_docs_make", ROOT / "docs" / "figures" / "make.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_speed_bars_are_not_stacked_on_a_log_axis():
    r = json.loads((ROOT / "docs" / "generated" / "bench" / "render.json").read_text())
    fig = _make().bench_speed_figure(r)
    log_axes = [ax for ax in fig.axes if ax.get_xscale() == "log"]
    assert len(log_axes) == 2
    for ax in log_axes:
        bars = ax.patches
        assert bars, "no bars"
        starts = [b.get_x() for b in bars]
        assert all(x == 0 for x in starts), f"bars stacked on a log axis (starts {starts})"
    widths = sorted(b.get_width() for b in log_axes[1].patches)
    want = sorted([r["forward_s"], r["backward_s"], r["jax_forward_s"], r["jax_backward_s"]])
    np.testing.assert_allclose(widths, want)
    assert "seconds" in log_axes[1].get_xlabel() and log_axes[1].get_legend() is not None
