"""Small fixed-size arrays: their rows as separate arrays, and unrolled products.

``jnp.dot`` on tiny operands lowers to XLA dot ops, each a separate library call; unrolled
elementwise arithmetic fuses with its neighbours, keeps a fixed summation order, and works on
a batch held in trailing axes.
"""

import jax
import jax.numpy as jnp


def rows(x) -> tuple:
    """The rows of ``x`` (along its first axis) as a tuple of arrays; a tuple is returned as is.

    The model's functions read their vectors through this, once, rather than one component at
    a time (``x[0]``, ``x[1]``, ...). The values are plain slices, which XLA fuses into their
    readers; their tangents are one split, whose transpose in reverse mode is one
    concatenation, where each single read would transpose to a pad of its cotangent to the
    whole of ``x`` plus an add (docs/performance.md). Nested tuples read a matrix.
    """
    if isinstance(x, tuple):
        return x
    return _rows(x)


@jax.custom_jvp
def _rows(x):
    return tuple(x[i] for i in range(x.shape[0]))


@_rows.defjvp
def _rows_jvp(primals, tangents):
    (x,), (tangent,) = primals, tangents
    parts = jax.lax.split(tangent, (1,) * x.shape[0])
    return _rows(x), tuple(jnp.squeeze(part, 0) for part in parts)


def matrix_rows(x) -> tuple:
    """``x[i][j]`` of a matrix (first two axes) as nested tuples (see :func:`rows`)."""
    return tuple(rows(row) for row in rows(x))


def dot(a, b):
    """$\\sum_i a_i b_i$ over the first axis, in a fixed order (trailing axes are batch axes)."""
    a, b = rows(a), rows(b)
    total = a[0] * b[0]
    for i in range(1, len(a)):
        total = total + a[i] * b[i]
    return total


def symmetric_matrix(entry, n: int):
    """The ``n`` x ``n`` matrix of ``entry(i, j)`` evaluated for ``i <= j`` only and mirrored.

    The result is exactly symmetric whatever the round-off of ``entry``; trailing axes of the
    entries are batch axes.
    """
    upper = {(i, j): entry(i, j) for i in range(n) for j in range(i, n)}
    return jnp.stack([jnp.stack([upper[min(i, j), max(i, j)] for j in range(n)]) for i in range(n)])
