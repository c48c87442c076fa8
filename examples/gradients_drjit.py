"""Gradients of an image loss with respect to transfer-function knots and voxels, in Dr.Jit.

One call renders every view differentiably (``dvr.render_rays``); ``dr.backward`` runs the
replayed adjoint, whose memory does not grow with the number of steps per ray. The
gradient of one knot is checked against a central difference.

    .venv/bin/python examples/gradients_drjit.py
"""

import numpy as np

import dvr
import drjit as dr  # after dvr, which points Dr.Jit at a usable libLLVM

scene = dvr.load_scene("scenes/analytic.toml")
vol, tf = scene.volume, scene.transfer
cams = [c.with_size(32, 32) for c in scene.cameras[:2]]
rays = dvr.Rays.from_cameras(cams, vol)
m = dvr.backend()  # drjit.llvm.ad (CPU) or drjit.cuda.ad (DVR_BACKEND=cuda)

# the target: the images of a TF with 30 % more absorption
with dr.suspend_grad():
    target = dvr.render_rays(vol, tf.emission, 1.3 * tf.absorption, rays, scene.settings)


def loss(q, k, grid):
    img = dvr.render_rays(vol, q, k, rays, scene.settings, grid=grid)
    d = img - target
    return dr.mean(d.x * d.x + d.y * d.y + d.z * d.z + d.w * d.w)


q = m.Float(tf.emission.ravel())                # 3R values, index 3k + c
k = m.Float(tf.absorption)                      # R values
grid = m.Float(vol.normalized().ravel())        # nz·ny·nx voxels of s
dr.enable_grad(q, k, grid)
L = loss(q, k, grid)
dr.backward(L)
g_k, g_grid = k.grad.numpy(), grid.grad.numpy()
print(f"loss {L[0]:.4e}; |dL/dkappa| = {np.linalg.norm(g_k):.3e}, "
      f"|dL/dvoxels| = {np.linalg.norm(g_grid):.3e}")

# check the κ entry with the largest gradient against a central difference (float32: a few
# 1e-3 relative)
j = int(np.argmax(np.abs(g_k)))
h = 1e-2 * max(float(tf.absorption[j]), 1e-2 * float(tf.absorption.max()))
with dr.suspend_grad():
    def at(x):
        kk = tf.absorption.copy()
        kk[j] = x
        return float(loss(m.Float(tf.emission.ravel()), m.Float(kk), None)[0])
    fd = (at(tf.absorption[j] + h) - at(tf.absorption[j] - h)) / (2 * h)
print(f"dL/dkappa[{j}]: replayed adjoint {g_k[j]:.6e}, central difference {fd:.6e}")
assert abs(g_k[j] - fd) <= 1e-2 * abs(fd), "the adjoint disagrees with finite differences"
