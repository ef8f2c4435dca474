"""Small batched 3-D helpers shared by the kernels, written so their cost is countable.

Arrays follow the kernel convention: leading axes index nodes, the last axis is ticks, so
`R[:, i, j]` is a vector over ticks and every elementwise operation runs on long,
contiguous vectors. Each helper states its scalar operation count, used for `Ops`.
"""

from __future__ import annotations

import numpy as np

from .nodes import Ops

__all__ = [
    "COMPOSE_OPS",
    "CROSS_OPS",
    "ROTATE_OPS",
    "cross_columns",
    "matmul",
    "rotate",
    "skew",
]

SHORT = 32  # tick counts below which one einsum call is faster than several passes
CROSS_OPS = Ops(mul=6, add=3)  # one cross product w x v
ROTATE_OPS = Ops(mul=9, add=6)  # one 3x3 matrix times a 3-vector
COMPOSE_OPS = Ops(mul=36, add=27)  # homogeneous product: R = Ra Rb, t = Ra tb + ta


def matmul(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X @ Y on the two axes before the tick axis: (..., a, b, T) x (..., b, c, T)."""
    if Y.shape[-1] == 1:  # Y is constant over ticks (H_k, P_k): one contraction
        return np.einsum("...ilt,...lj->...ijt", X, Y[..., 0])
    if X.shape[-1] == 1:
        return np.einsum("...il,...ljt->...ijt", X[..., 0], Y)
    if X.shape[-1] < SHORT and X.shape == Y.shape:  # few ticks: one call beats many
        return np.einsum("...ilt,...ljt->...ijt", X, Y)
    out = X[..., :, 0, None, :] * Y[..., None, 0, :, :]
    term = np.empty_like(out)
    for l in range(1, X.shape[-2]):
        out += np.multiply(X[..., :, l, None, :], Y[..., None, l, :, :], out=term)
    return out


def rotate(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R v for a rotation or homogeneous A (..., >=3, >=3, T) and v (..., 3, T): (..., 3, T)."""
    if A.shape[-1] < SHORT and A.shape[-1] == v.shape[-1] and A.shape[:-3] == v.shape[:-2]:
        return np.einsum("...ijt,...jt->...it", A[..., :3, :3, :], v)
    return (
        A[..., :3, 0, :] * v[..., 0, None, :]
        + A[..., :3, 1, :] * v[..., 1, None, :]
        + (A[..., :3, 2, :] * v[..., 2, None, :])
    )


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix of w, skew(w) v = w x v: (..., 3, T) -> (..., 3, 3, T)."""
    K = np.zeros((*w.shape[:-2], 3, 3, w.shape[-1]))
    K[..., 0, 1, :], K[..., 0, 2, :], K[..., 1, 2, :] = -w[..., 2, :], w[..., 1, :], -w[..., 0, :]
    K[..., 1, 0, :], K[..., 2, 0, :], K[..., 2, 1, :] = w[..., 2, :], -w[..., 1, :], w[..., 0, :]
    return K


def cross_columns(w: np.ndarray, X: np.ndarray) -> np.ndarray:
    """w x X[:, c] for every column c: w (..., 3, T), X (..., 3, m, T) -> (..., 3, m, T).

    Written out component by component: 6 mul and 3 add per column.
    """
    w0, w1, w2 = (w[..., i, None, :] for i in range(3))
    x0, x1, x2 = X[..., 0, :, :], X[..., 1, :, :], X[..., 2, :, :]
    out = np.empty(np.broadcast_shapes(w.shape[:-2], X.shape[:-3]) + X.shape[-3:])
    term = np.empty_like(out[..., 0, :, :])
    for row, (a, xb, b, xa) in enumerate(((w1, x2, w2, x1), (w2, x0, w0, x2), (w0, x1, w1, x0))):
        np.multiply(a, xb, out=out[..., row, :, :])
        out[..., row, :, :] -= np.multiply(b, xa, out=term)
    return out
