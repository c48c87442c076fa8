"""A ten-line optimisation loop of your own: recover the absorption knots with Adam.

The emission is known; κ = κ_0·softplus(z) keeps it non-negative, and ``drjit.opt.Adam``
moves z. Each iteration is one differentiable render and one replayed adjoint.

    .venv/bin/python examples/custom_loop.py
"""

import numpy as np

import dvr
import drjit as dr  # after dvr, which points Dr.Jit at a usable libLLVM
from drjit.opt import Adam
from fit.sampling import sample_histogram

scene = dvr.load_scene("scenes/analytic.toml")
vol, tf = scene.volume, scene.transfer
rays = dvr.Rays.from_cameras([c.with_size(24, 24) for c in scene.cameras[:4]], vol)
m = dvr.backend()
q = m.Float(tf.emission.ravel())
with dr.suspend_grad():
    target = dvr.render_rays(vol, q, tf.absorption, rays, scene.settings)
k0 = float(tf.absorption.max())

opt = Adam(lr=0.2)
opt["z"] = m.Float(np.zeros(tf.knots))                    # κ = κ_0·softplus(0) to start
for it in range(300):
    k = k0 * dr.log(1 + dr.exp(opt["z"]))
    d = dvr.render_rays(vol, q, k, rays, scene.settings) - target
    loss = dr.mean(d.x * d.x + d.y * d.y + d.z * d.z + d.w * d.w)
    dr.backward(loss)
    opt.step()
    if it in (0, 299):
        print(f"iteration {it + 1}: loss {loss[0]:.3e}")

k_fit = k0 * np.log1p(np.exp(opt["z"].numpy()))
# only knots whose s values the rays sample leave a trace in the images
_, _, weight = sample_histogram(vol, rays, vol.step_length(scene.settings.step), knots=tf.knots)
seen = weight >= 1.0
err = np.abs(k_fit - tf.absorption)[seen].max() / k0
print(f"largest absorption error on the {seen.sum()} sampled knots: {err:.4f} of max kappa")
assert err < 0.05
