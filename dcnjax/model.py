"""The two-layer graph convolution network of eq. 13 (docs/method.md §5)."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class DCN(nn.Module):
    """φ(X) = softmax(M · ReLU(M X W⁽⁰⁾) W⁽¹⁾) (eq. 13), returned as logits.

    The module is generic over the operator ``M``: pass the PageRank digraph operator
    (:func:`~dcnjax.digraph_operator`) for φ_DCN or the GCN operator
    (:func:`~dcnjax.gcn_operator`) for φ_GCN; the parameters are the same either way.
    ``__call__`` returns the pre-softmax logits ``M · ReLU(M X W⁽⁰⁾) W⁽¹⁾`` (use
    ``jax.nn.softmax`` for φ); class 1 is "on an optimal trajectory", P(O = 1 | S).

    Attributes:
      hidden: width of the hidden layer (64, as the φ_GCN reference).
      classes: number of output classes (2).
      use_bias: add a bias after each ``X W`` product (eq. 13 has none; off by default).
      weight_init: ``"lecun"`` (flax's default, zero biases) or ``"uniform"``: weights and biases
        U(±1/√width), pygcn's ``GraphConvolution`` (the φ_GCN reference's).

    The operator is a dense ``(n, n)`` matrix or any object with ``shape`` and ``@`` (the
    chain operators of :mod:`dcnjax.episode_graph`).
    """

    hidden: int = 64
    classes: int = 2
    use_bias: bool = False
    weight_init: str = "lecun"

    @nn.compact
    def __call__(self, operator: jax.Array, features: jax.Array) -> jax.Array:
        """Logits of shape ``(n, classes)`` for ``operator`` (n, n) and ``features`` (n, c)."""
        if operator.ndim != 2 or operator.shape[0] != operator.shape[1]:
            raise ValueError(f"operator must be a square (n, n) matrix, got {operator.shape}")
        if features.ndim != 2 or features.shape[0] != operator.shape[0]:
            raise ValueError(
                f"features must have shape (n, c) with n = {operator.shape[0]} nodes, "
                f"got {features.shape}"
            )
        hidden = nn.relu(self._convolve(operator, features, self.hidden, "layer_0"))
        return self._convolve(operator, hidden, self.classes, "layer_1")

    def _convolve(self, operator, x, width, name):
        """M X W, multiplied in the cheaper order: (M X) W when X is narrower than W."""
        if self.weight_init == "uniform":
            bound = 1.0 / width ** 0.5
            kernel_init = bias_init = lambda key, shape, dtype=jnp.float32: jax.random.uniform(
                key, shape, dtype, -bound, bound)
        else:
            kernel_init, bias_init = nn.initializers.lecun_normal(), nn.initializers.zeros
        dense = nn.Dense(width, use_bias=False, kernel_init=kernel_init, name=name)
        if x.shape[-1] < width:
            out = dense(_multiply(operator, x))
        else:
            out = _multiply(operator, dense(x))
        if self.use_bias:
            out = out + self.param(f"{name}_bias", bias_init, (width,))
        return out


def _multiply(operator, x):
    return jnp.dot(operator, x) if isinstance(operator, (jax.Array, np.ndarray)) else operator @ x
