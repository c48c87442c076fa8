"""Overhead of calling the Dr.Jit renderer from JAX (``dvr.jax``), printed as JSON.

On the CT head scene at 128×128 (one view, the scene's TF), with kernels cached (each
timing is the median of ``--reps`` calls (default 15) after 3 warm-up calls, direct and
through JAX timed alternately):

- ``render_s``: ``DrjitRenderer.render`` called directly (NumPy in and out);
- ``bridge_render_s``: the same through a jitted JAX function (``jax_render_vjp``);
- ``grad_direct_s``: ``render_for_vjp`` + ``vjp`` called directly;
- ``bridge_grad_s``: a jitted ``jax.value_and_grad`` of an L2 loss through the bridge;
- ``overhead_*``: the differences, and as fractions of the direct times.

Usage: ``python bench/bridge.py [--size 128] [--reps 15] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from dvr.io import load_scene  # noqa: E402
from dvr.jax import DrjitRenderer, jax_render_vjp  # noqa: E402


def _time_pair(fa, fb, reps=15, warm=3):
    """Medians of ``fa`` and ``fb``, timed alternately (a, b, a, b, …) after ``warm`` calls
    of each, so that a drift of the machine's load or clock falls on both alike."""
    for _ in range(warm):
        fa()
        fb()
    ta, tb = [], []
    for _ in range(reps):
        for fn, ts in ((fa, ta), (fb, tb)):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return statistics.median(ta), statistics.median(tb)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--reps", type=int, default=15, help="timed calls of each (alternating)")
    ap.add_argument("--out", help="also write the JSON line to this file")
    a = ap.parse_args()
    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    cam = sc.cameras[0].with_size(a.size, a.size)
    tf = sc.transfer
    r = DrjitRenderer(sc.volume, [cam], tf.knots, sc.settings)
    q, k = tf.emission.astype(np.float32), tf.absorption.astype(np.float32)
    target = r.render(q, k) * 0.9

    f = jax_render_vjp(r)
    fj = jax.jit(f)
    render_s, bridge_render_s = _time_pair(lambda: r.render(q, k), lambda: fj(q, k).block_until_ready(),
                                           a.reps)

    def direct_grad():
        img = r.render_for_vjp(q, k)
        r.vjp(q, k, 2 * (img - target))
    tj = jnp.asarray(target)
    vg = jax.jit(jax.value_and_grad(lambda a, b: jnp.sum((f(a, b) - tj) ** 2), argnums=(0, 1)))
    grad_direct_s, bridge_grad_s = _time_pair(direct_grad, lambda: jax.block_until_ready(vg(q, k)), a.reps)
    out = {
        "scene": "scenes/ct_head.toml", "image": [a.size, a.size], "kernels": "cached",
        "render_s": render_s, "bridge_render_s": bridge_render_s,
        "overhead_render_s": bridge_render_s - render_s,
        "overhead_render_fraction": (bridge_render_s - render_s) / render_s,
        "grad_direct_s": grad_direct_s, "bridge_grad_s": bridge_grad_s,
        "overhead_grad_s": bridge_grad_s - grad_direct_s,
        "overhead_grad_fraction": (bridge_grad_s - grad_direct_s) / grad_direct_s,
        "note": "both gradients are one primal pass (graph kept) + one replayed adjoint; "
                "other processes on the machine make these timings noisy: compare within one run",
    }
    out.update(command="python bench/bridge.py " + " ".join(sys.argv[1:]),
               load_avg_1min=round(os.getloadavg()[0], 2), cpu_count=os.cpu_count())
    emit_json(out, a.out, "bridge.py")


if __name__ == "__main__":
    main()
