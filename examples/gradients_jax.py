"""The Dr.Jit renderer as a JAX function: ``jax.grad`` and ``jax.jit`` of an image loss.

``dvr.jax.image_function`` returns ``f(emission, absorption) -> images (V, H, W, 4)``;
its reverse mode is the replayed adjoint (one render + one adjoint per gradient), so it
composes with any JAX code: here a loss with a smoothness term, jitted.

    .venv/bin/python examples/gradients_jax.py
"""

import jax
import jax.numpy as jnp
import numpy as np

import dvr
from dvr.jax import image_function

scene = dvr.load_scene("scenes/analytic.toml")
tf = scene.transfer
cams = [c.with_size(32, 32) for c in scene.cameras[:2]]
render = image_function(scene.volume, cams, tf.knots, scene.settings)
target = render(tf.emission, 1.3 * tf.absorption)       # (2, 32, 32, 4)


@jax.jit
def loss(q, k):
    img = render(q, k)
    return jnp.mean((img - target) ** 2) + 1e-3 * jnp.mean(jnp.diff(k) ** 2)


q, k = jnp.asarray(tf.emission, jnp.float32), jnp.asarray(tf.absorption, jnp.float32)
value, (g_q, g_k) = jax.value_and_grad(loss, argnums=(0, 1))(q, k)
print(f"loss {value:.4e}; gradient shapes {g_q.shape}, {g_k.shape}; "
      f"|dL/dkappa| = {float(jnp.linalg.norm(g_k)):.3e}")

# a small step down the gradient lowers the loss
step = 0.1 * float(value) / float(jnp.sum(g_k * g_k))        # predicts a 10 % decrease
lower = loss(q, k - step * g_k)
print(f"after one gradient step on kappa: loss {lower:.4e}")
assert float(lower) < float(value)
assert np.all(np.isfinite(np.asarray(g_q))) and g_q.shape == (tf.knots, 3)
