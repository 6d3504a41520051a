"""Products of small fixed-size arrays written as unrolled multiply-adds.

``jnp.dot`` on tiny operands lowers to XLA dot ops, each a separate library call; unrolled
elementwise arithmetic fuses with its neighbours, keeps a fixed summation order, and works on
a batch held in trailing axes.
"""


def dot(a, b):
    """$\\sum_i a_i b_i$ over the first axis, in a fixed order (trailing axes are batch axes)."""
    total = a[0] * b[0]
    for i in range(1, a.shape[0]):
        total = total + a[i] * b[i]
    return total
