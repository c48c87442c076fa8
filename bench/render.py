"""Benchmark of the Dr.Jit renderer (and the JAX reference) on the CT head scene.

    .venv/bin/python bench/render.py [--quick] [--no-jax]

Prints ONE JSON object. The workload: ``scenes/ct_head.toml``'s volume and transfer
function, rendered at 256×256 (``--quick``: 64×64) from the scene's first orbit view, with
the step fraction chosen so that the ray through the image centre takes about 512 samples.
A ray's sample count is ``ceil(L/Δ)`` (L its path length in the box, Δ the world step; no
jitter, no early termination); ``samples`` is the exact sum over all rays.

Fields (times are the best of several runs, seconds):
    samples_per_s        primal samples per second with compiled (cached) kernels.
    first_call_s         the first primal render in a fresh process (kernel tracing and
                         compilation included); ``first_call_cache`` says whether Dr.Jit's
                         on-disk kernel cache ``~/.drjit`` already existed, which can make it
                         faster (``first_call_note``); ``first_call_uncached_s`` is the same
                         with ``HOME`` pointing at an empty folder (no cached kernels).
    forward_s            forward render with gradients enabled on the TF knots, plus the L2
                         image loss against a fixed target image.
    backward_s           (forward + replayed adjoint + reading the knot gradients) − forward_s.
    backward_over_forward  backward_s / forward_s.
    jacobian_s           one Jacobian call as LM makes it (``dvr.jax.DrjitRenderer.jacobian``:
                         a primal render, then the replay that writes every hit ray's
                         derivatives with respect to every knot, N×R×5 floats, copied to
                         NumPy) on the rays that hit the box, with the TF resampled to
                         R = 64 knots (the fitting benchmark's knot count);
                         ``jacobian_primal_s`` is the primal render of the same renderer.
    jacobian_over_forward  (jacobian_s − jacobian_primal_s) / jacobian_primal_s: the cost
                         of one replay in forward passes (issue target ≤ 3).
    peak_mb_by_steps     for 128, 512 and 2048 samples on the central ray (same image): the
                         growth of the peak resident set (``ru_maxrss``, MB) over one
                         gradient pass, each in a fresh subprocess, measured from right before
                         the pass (after loading the scene and rendering the target; the
                         kernel's peak-RSS mark is reset there via /proc/self/clear_refs) to
                         right after it, so it includes compiling the adjoint kernel;
                         ``peak_mb_by_steps_warm`` compiles it first on an 8×8 image.
                         ``peak_rss_during_gradient_mb``: the process's whole peak resident set
                         during the pass; ``growth_128_to_2048`` is its 2048/128 ratio (the
                         increments alone, ~1 MB, are too small for a stable ratio) and
                         ``growth_mb_128_to_2048`` the difference of the increments.
    jax_samples_per_s, jax_backward_over_forward
                         the same for ``dvr.verify.reference.render_rays`` (jitted, warmed up; the
                         same sample count, although its scan runs ``max_steps`` iterations
                         for every ray); ``jax_image`` says which image size it used (128×128
                         if 256×256 takes too long).
    load_avg_1min_*      the machine's load: the timings are only as good as the machine was
                         idle.
Not part of the test-suite.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from emit import emit_json  # noqa: E402  (bench/emit.py: one JSON line, --out)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENE = ROOT / "scenes" / "ct_head.toml"
MID_SAMPLES = 512


def _setup(size: int, mid_samples: int):
    import numpy as np

    from dvr.io import load_scene
    from dvr.model import intersect_box

    sc = load_scene(SCENE)
    cam = sc.cameras[0].with_size(size, size)
    vol, tf = sc.volume, sc.transfer
    o, d = cam.rays()
    tn, tf_ = intersect_box(o, d, vol.box_min, vol.box_max)
    L = np.maximum(tf_ - np.maximum(tn, 0.0), 0.0)
    mid = (size // 2) * size + size // 2
    step_world = float(L[mid]) / mid_samples
    step = step_world / min(vol.spacing)
    samples = int(np.sum(np.ceil(L[L > 0] / step_world)))
    return dict(scene=sc, cam=cam, volume=vol, tf=tf, step=step, step_world=step_world,
                samples=samples, L=L, mid_samples=int(np.ceil(L[mid] / step_world)))


class _DrJit:
    """Dr.Jit arrays and passes for one setup."""

    def __init__(self, s, cam=None):
        import drjit as dr
        import numpy as np

        from dvr.march import types
        from dvr.model import Rays
        from dvr.render import render_rays

        vol, tf, sc = s["volume"], s["tf"], s["scene"]
        self.dr, self.vol = dr, vol
        self.render_rays = lambda grid, em, ab, rays, st: render_rays(vol, em, ab, rays, st)
        self.m = m = types()
        self.rays = Rays.from_cameras([cam or s["cam"]], vol)
        self.st = sc.settings.with_(step=s["step"], jitter_seed=None, early_termination=None)
        self.grid = None
        self.em_np = tf.emission.ravel().astype(np.float32)
        self.ab_np = tf.absorption.astype(np.float32)
        self.em, self.ab = m.Float(self.em_np), m.Float(self.ab_np)
        with dr.suspend_grad():  # the target: the image of a dimmer, more transparent TF
            t = self.render_rays(None, m.Float(0.8 * self.em_np), m.Float(0.7 * self.ab_np),
                                 self.rays, self.st)
        dr.eval(t)
        self.target = t

    def primal(self):
        dr = self.dr
        with dr.suspend_grad():
            out = self.render_rays(self.grid, self.em, self.ab, self.rays, self.st)
        dr.eval(out)
        dr.sync_thread()
        return out

    def _loss(self):
        dr, m = self.dr, self.m
        em, ab = m.Float(self.em_np), m.Float(self.ab_np)
        dr.enable_grad(em, ab)
        out = self.render_rays(self.grid, em, ab, self.rays, self.st)
        t = self.target
        loss = dr.sum(dr.square(out.x - t.x) + dr.square(out.y - t.y) + dr.square(out.z - t.z)
                      + dr.square(out.w - t.w))
        return em, ab, loss

    def forward(self):
        dr = self.dr
        _, _, loss = self._loss()
        dr.eval(loss)
        dr.sync_thread()

    def forward_backward(self):
        dr = self.dr
        em, ab, loss = self._loss()
        dr.backward(loss)
        g = (dr.grad(em), dr.grad(ab))
        dr.eval(g)
        dr.sync_thread()
        return g


def _jacobian_cost(s, reps, knots: int = 64) -> dict:
    """``jacobian_s``, ``jacobian_primal_s``, ``jacobian_over_forward`` (module docstring)."""
    import numpy as np

    from dvr.jax import DrjitRenderer

    tf = s["tf"] if s["tf"].knots == knots else s["tf"].resampled(knots)
    st = s["scene"].settings.with_(step=s["step"], jitter_seed=None, early_termination=None)
    r = DrjitRenderer(s["volume"], [s["cam"]], knots, st, keep=s["L"] > 0)
    q, k = tf.emission.astype(np.float32), tf.absorption.astype(np.float32)
    r.render(q, k)
    r.jacobian(q, k)  # compile both
    tp = min(_best(lambda: r.render(q, k), reps))
    tj = min(_best(lambda: r.jacobian(q, k), reps))
    return {"jacobian_s": tj, "jacobian_primal_s": tp, "jacobian_knots": knots,
            "jacobian_over_forward": (tj - tp) / tp}


def _best(fn, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return ts


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark (Linux >= 4.0: ``/proc/self/clear_refs`` ← 5), so
    that ``ru_maxrss`` restarts from the current resident set; False where not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _child(argv) -> dict:
    import numpy as np

    a = argparse.ArgumentParser()
    a.add_argument("what")
    a.add_argument("--size", type=int)
    a.add_argument("--mid", type=int, default=MID_SAMPLES)
    a.add_argument("--reps", type=int, default=3)
    args = a.parse_args(argv)
    s = _setup(args.size, args.mid)
    if args.what == "first":
        import drjit as dr

        from dvr.render import render

        t0 = time.perf_counter()
        render(s["volume"], s["tf"], s["cam"], s["scene"].settings, step=s["step"])
        dr.sync_thread()
        return {"first_call_s": time.perf_counter() - t0}
    if args.what in ("mem", "mem-warm"):
        import gc

        if args.what == "mem-warm":
            warm = _DrJit(s, s["cam"].with_size(8, 8))
            warm.forward_backward()  # compiles the adjoint kernel on a tiny image
            del warm
        big = _DrJit(s)  # uploads the arrays and renders the target (primal kernel)
        gc.collect()
        reset = _reset_peak_rss()
        r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
        big.forward_backward()
        r1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return {"peak_mb": (r1 - r0) / 1024.0, "maxrss_before_mb": r0 / 1024.0, "reset": reset,
                "maxrss_after_mb": r1 / 1024.0, "mid_samples": s["mid_samples"]}
    if args.what == "jax":
        import jax
        import jax.numpy as jnp

        from dvr.verify import reference as ref

        vol, tf, cam = s["volume"], s["tf"], s["cam"]
        o, d = cam.rays()
        o, d = jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32)
        grid = jnp.asarray(vol.normalized())
        em, ab = jnp.asarray(tf.emission, jnp.float32), jnp.asarray(tf.absorption, jnp.float32)
        max_steps = int(np.ceil(s["L"].max() / s["step_world"])) + 2
        kw = dict(spacing=vol.spacing, origin=vol.origin, step_length=s["step_world"],
                  background=s["scene"].settings.background, max_steps=max_steps)

        def img(grid, em, ab, o, d):
            return ref.render_rays(grid, em, ab, o, d, **kw)

        fwd = jax.jit(img)
        target = jax.block_until_ready(fwd(grid, 0.8 * em, 0.7 * ab, o, d))

        def loss(em, ab, grid, o, d):
            return jnp.sum((img(grid, em, ab, o, d) - target) ** 2)

        floss = jax.jit(loss)
        vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
        jax.block_until_ready(floss(em, ab, grid, o, d))
        jax.block_until_ready(vg(em, ab, grid, o, d))
        tp = _best(lambda: jax.block_until_ready(fwd(grid, em, ab, o, d)), args.reps)
        tf_ = _best(lambda: jax.block_until_ready(floss(em, ab, grid, o, d)), args.reps)
        tb = _best(lambda: jax.block_until_ready(vg(em, ab, grid, o, d)), args.reps)
        f, fb = float(min(tf_)), float(min(tb))
        return {"jax_samples_per_s": s["samples"] / min(tp), "jax_primal_s": float(min(tp)),
                "jax_times_s": {"primal": tp, "forward_loss": tf_, "value_and_grad": tb},
                "jax_forward_s": f,
                "jax_backward_s": fb - f, "jax_backward_over_forward": (fb - f) / f,
                "jax_max_steps": max_steps}
    raise SystemExit(f"bench/render.py: unknown child task {args.what!r}")


def _run_child(args, timeout, env=None):
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *map(str, args)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "--child":
        print(json.dumps(_child(argv[1:])))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="64×64 image, fewer repetitions")
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX reference")
    ap.add_argument("--out", help="also write the JSON object to this file")
    args = ap.parse_args(argv)
    size = 64 if args.quick else 256
    reps = 3 if args.quick else 5

    cache = Path.home() / ".drjit"
    out = {"scene": "scenes/ct_head.toml", "view": 0, "image": [size, size],
           "load_avg_1min_start": round(os.getloadavg()[0], 2)}
    out["first_call_cache"] = cache.is_dir()
    first = _run_child(["first", "--size", size], timeout=600)
    out["first_call_s"] = first["first_call_s"]
    import tempfile

    with tempfile.TemporaryDirectory() as home:  # an empty ~/.drjit: no cached kernels
        env = dict(os.environ, HOME=home)
        out["first_call_uncached_s"] = _run_child(["first", "--size", size], timeout=600, env=env)["first_call_s"]
    out["first_call_note"] = ("first render in a fresh process, tracing + LLVM compilation included; "
                              "Dr.Jit's disk cache ~/.drjit (existed before: first_call_cache) "
                              "can make it faster")

    import drjit as dr
    import numpy as np

    s = _setup(size, MID_SAMPLES)
    out.update(step_fraction=s["step"], step_world_mm=s["step_world"],
               samples_middle_ray=s["mid_samples"], rays=size * size,
               rays_hit=int(np.count_nonzero(s["L"] > 0)), samples=s["samples"],
               backend="llvm", threads=dr.thread_count(), cpu_count=os.cpu_count())
    b = _DrJit(s)
    b.primal()
    b.forward_backward()  # compile everything
    tp = _best(b.primal, reps)
    out["primal_s"] = float(min(tp))
    out["samples_per_s"] = s["samples"] / min(tp)
    tf = _best(b.forward, reps)
    tb = _best(b.forward_backward, reps)
    f, fb = float(min(tf)), float(min(tb))
    out["forward_s"] = f
    out["backward_s"] = fb - f
    out["backward_over_forward"] = (fb - f) / f
    out.update(_jacobian_cost(s, reps))
    out["loss"] = "L2: sum over pixels and RGBA of (image - target)^2; target = image of 0.8*q, 0.7*kappa; grads w.r.t. q and kappa knots"

    for key, what in (("peak_mb_by_steps", "mem"), ("peak_mb_by_steps_warm", "mem-warm")):
        peaks = {}
        for n in (128, 512, 2048):
            r = _run_child([what, "--size", size, "--mid", n], timeout=600)
            peaks[str(n)] = round(r["peak_mb"], 2)
            if what == "mem":
                out.setdefault("maxrss_before_gradient_mb", {})[str(n)] = round(r["maxrss_before_mb"], 1)
                out.setdefault("peak_rss_during_gradient_mb", {})[str(n)] = round(r["maxrss_after_mb"], 1)
                out["peak_rss_mark_reset"] = r["reset"]
        out[key] = peaks
    p, rss = out["peak_mb_by_steps"], out["peak_rss_during_gradient_mb"]
    # the pass's own growth is ~1 MB at every step count, too small for a stable ratio of
    # increments; the ratio is of the peak resident set during the pass (the process total)
    out["growth_128_to_2048"] = rss["2048"] / rss["128"]
    out["growth_mb_128_to_2048"] = round(p["2048"] - p["128"], 2)
    out["peak_note"] = ("ru_maxrss after minus right before one forward+backward pass (L2 loss, knot "
                        "gradients) in a fresh process per step count, after loading the scene and "
                        "rendering the target, with the kernel's peak-RSS mark reset right before "
                        "(peak_rss_mark_reset; else earlier peaks hide the pass); peak_mb_by_steps "
                        "includes compiling the adjoint kernel (or loading it from ~/.drjit), peak_mb_by_steps_warm compiled it "
                        "first on an 8x8 image. The replayed adjoint stores nothing per step.")

    if not args.no_jax:
        jsize = size
        try:
            r = _run_child(["jax", "--size", jsize, "--reps", 3 if args.quick else 3], timeout=540)
        except subprocess.TimeoutExpired:
            jsize = size // 2
            r = _run_child(["jax", "--size", jsize, "--reps", 2], timeout=540)
        out.update(r)
        out["jax_image"] = [jsize, jsize]
        if jsize != size:
            out["jax_note"] = f"the JAX reference took too long at {size}x{size}; measured at {jsize}x{jsize}"
    out["load_avg_1min_end"] = round(os.getloadavg()[0], 2)
    out["timing_note"] = (f"best of {reps} runs (JAX: best of 3) on a shared {os.cpu_count()}-core "
                          "machine; a load average above the core count means other processes "
                          "competed for the CPUs")
    emit_json(out, args.out, "render.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
