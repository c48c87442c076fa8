"""Forward-mode directional derivatives: how every pixel changes along one direction in
knot space, in Dr.Jit (``dr.forward``) and in JAX (``jax.jvp``), against a central
difference.

    .venv/bin/python examples/forward_mode.py
"""

import jax
import numpy as np

import dvr
import drjit as dr  # after dvr, which points Dr.Jit at a usable libLLVM
from dvr.jax import image_function

scene = dvr.load_scene("scenes/analytic.toml")
vol, tf = scene.volume, scene.transfer
cams = [scene.cameras[0].with_size(32, 32)]
rays = dvr.Rays.from_cameras(cams, vol)
m = dvr.backend()
# a random direction that leaves κ = 0 knots alone (κ ± h·direction stays >= 0)
direction = np.random.default_rng(0).standard_normal(tf.knots) * tf.absorption.max()
direction[tf.absorption <= 0] = 0.0

# Dr.Jit: seed the tangent of κ, propagate forward to the image
k = m.Float(tf.absorption)
dr.enable_grad(k)
img = dvr.render_rays(vol, tf.emission, k, rays, scene.settings)
dr.set_grad(k, m.Float(direction))
d_img = dr.forward_to(img)                              # RGBA per ray
d_alpha = d_img.w.numpy()

# JAX: the same through jax.jvp
render = image_function(vol, cams, tf.knots, scene.settings, mode="forward")
q = tf.emission.astype(np.float32)
_, d_jax = jax.jvp(render, (q, tf.absorption.astype(np.float32)),
                   (np.zeros_like(q), direction.astype(np.float32)))
d_alpha_jax = np.asarray(d_jax)[0, ..., 3].ravel()

# central difference of alpha along the direction
h = 1e-3
with dr.suspend_grad():
    plus = dvr.render_rays(vol, tf.emission, tf.absorption + h * direction, rays, scene.settings).w.numpy()
    minus = dvr.render_rays(vol, tf.emission, tf.absorption - h * direction, rays, scene.settings).w.numpy()
fd = (plus - minus) / (2 * h)
scale = np.abs(fd).max()
print(f"directional derivative of alpha: max |Dr.Jit - FD| = {np.abs(d_alpha - fd).max() / scale:.2e}, "
      f"max |JAX - Dr.Jit| = {np.abs(d_alpha_jax - d_alpha).max() / scale:.2e} (of its peak)")
assert np.abs(d_alpha - fd).max() <= 1e-2 * scale
assert np.abs(d_alpha_jax - d_alpha).max() <= 1e-5 * scale
