"""Actor and critic networks (the paper's section 2.4): convolutions over the patch, then dense layers.

The convolutions are written as patch extraction (static slices) followed by one dense matmul. On CPU,
XLA's native convolution inside `lax.scan` is several times slower than this form for the tiny 11x11
inputs here (see the README's benchmark); the two are numerically the same operation.
"""
from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def extract_patches(x: jax.Array, k: int, stride: int) -> jax.Array:
    """[B, H, W, C] -> [B, H', W', k*k*C]: every k x k window (VALID padding), by static slicing.

    (For non-overlapping windows a reshape and transpose is the other way, a little slower inside the
    update: docs/speed.md#design-choices-measured.)"""
    b, h, w, c = x.shape
    ho, wo = (h - k) // stride + 1, (w - k) // stride + 1
    cols = [x[:, i: i + stride * (ho - 1) + 1: stride, j: j + stride * (wo - 1) + 1: stride, :]
            for i in range(k) for j in range(k)]
    return jnp.concatenate(cols, axis=-1)


def small_uniform(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
    """U(-3e-3, 3e-3), the output-layer initialisation of Lillicrap et al.: actions start near zero."""
    return jax.random.uniform(key, shape, dtype, -3e-3, 3e-3)


class PatchConv(nn.Module):
    """A VALID 2-D convolution computed as window extraction plus a dense layer."""

    features: int
    kernel: int
    stride: int = 1

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return nn.Dense(self.features)(extract_patches(x, self.kernel, self.stride))


class JoinDense(nn.Module):
    """A dense layer on the concatenation [x, g], computed as x @ W_x + g @ W_g + b.

    The same function, and the same initial distribution, as `nn.Dense` on the concatenation (W_x and
    W_g are each their rows of a LeCun-normal draw for all n_x + n_g inputs), without the concatenation: where only
    g's gradient is wanted (the critic inside the actor's loss, whose action enters through g) XLA then
    skips the product for x's (one kernel sliced in two was slower: docs/speed.md#design-choices-measured).
    """

    features: int

    @nn.compact
    def __call__(self, x: jax.Array, g: jax.Array) -> jax.Array:
        n, m = x.shape[-1], g.shape[-1]
        part = lambda rows: lambda key, _: nn.initializers.lecun_normal()(key, (n + m, self.features))[rows]
        w_x = self.param("kernel_x", part(slice(0, n)), (n, self.features))
        w_g = self.param("kernel_g", part(slice(n, n + m)), (m, self.features))
        return x @ w_x + g @ w_g + self.param("bias", nn.initializers.zeros_init(), (self.features,))


def expand_goal(goal: jax.Array) -> jax.Array:
    """[B, 2] goal vector -> [B, 6]: itself, its unit direction, its length r and -log(1 - r); anything
    after the vector (a diff-drive robot's velocities, [B, 4]) is passed on as it is.

    The observation's length r = d / (d + scale) squeezes both ends of the distance range; the unit
    direction keeps full angular precision next to the goal, and -log(1 - r) (about log d far away)
    keeps distances apart far from it. Fixed features, no parameters.
    """
    g, rest = (goal, None) if goal.shape[-1] == 2 else (goal[..., :2], goal[..., 2:])
    r = jnp.linalg.norm(g, axis=-1, keepdims=True)
    unit = g / jnp.maximum(r, 1e-6)
    parts = [g, unit, r, -jnp.log1p(-jnp.minimum(r, 0.999))]
    return jnp.concatenate(parts if rest is None else parts + [rest], axis=-1)


class Trunk(nn.Module):
    """Shared structure: convolutions over the patch, the goal (and action) joined in, dense layers."""

    conv: Sequence[tuple[int, int, int]]  # (features, kernel, stride) per convolution
    hidden: Sequence[int]
    goal_features: int
    scan: bool = False  # the sensor is a lidar scan [B, beams(, 2)]: one dense layer reads it, no convolution

    @nn.compact
    def __call__(self, patch: jax.Array, goal: jax.Array, action: jax.Array | None = None) -> jax.Array:
        extra = expand_goal(goal) if action is None else jnp.concatenate([expand_goal(goal), action], -1)
        if self.scan:
            x = nn.relu(nn.Dense(self.hidden[0], name="ScanDense")(patch.reshape(patch.shape[0], -1)))
        else:
            x = patch[..., None] if patch.ndim == 3 else patch  # [B, P, P] or [B, P, P, channels]
            for features, kernel, stride in self.conv:
                x = nn.relu(PatchConv(features, kernel, stride)(x))
        x = x.reshape(x.shape[0], -1)
        # explicit names, in the order of the layers: Dense_0 the goal branch, Dense_1 the joining layer
        g = nn.relu(nn.Dense(self.goal_features, name="Dense_0")(extra))
        x = nn.relu(JoinDense(self.hidden[0], name="Dense_1")(x, g))
        for i, h in enumerate(self.hidden[1:]):
            x = nn.relu(nn.Dense(h, name=f"Dense_{i + 2}")(x))
        return x


class Actor(nn.Module):
    """patch [B, P, P] (or [B, P, P, C]), goal [B, 2] -> action [B, 2] in (-1, 1) (tanh); `pre_tanh=True` returns the
    activations before the tanh as well."""

    conv: Sequence[tuple[int, int, int]]
    hidden: Sequence[int]
    goal_features: int
    scan: bool = False

    @nn.compact
    def __call__(self, patch: jax.Array, goal: jax.Array, pre_tanh: bool = False):
        x = Trunk(self.conv, self.hidden, self.goal_features, self.scan)(patch, goal)
        u = nn.Dense(2, kernel_init=small_uniform, bias_init=small_uniform)(x)
        return (jnp.tanh(u), u) if pre_tanh else jnp.tanh(u)


class Critic(nn.Module):
    """patch [B, P, P], goal [B, 2], action [B, 2] -> Q [B] (linear output)."""

    conv: Sequence[tuple[int, int, int]]
    hidden: Sequence[int]
    goal_features: int
    scan: bool = False

    @nn.compact
    def __call__(self, patch: jax.Array, goal: jax.Array, action: jax.Array) -> jax.Array:
        x = Trunk(self.conv, self.hidden, self.goal_features, self.scan)(patch, goal, action)
        return nn.Dense(1)(x)[:, 0]
