"""Products of small fixed-size arrays written as unrolled multiply-adds.

``jnp.dot`` on tiny operands lowers to XLA dot ops whose accumulation order (and use of fused
multiply-add) depends on the batch size and on how a batch is sharded over devices; unrolled
elementwise arithmetic gives bit-identical results for any batch or device layout, and is no
slower at these sizes.
"""


def dot(a, b):
    """$\\sum_i a_i b_i$ over the last axis, in a fixed order."""
    total = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        total = total + a[..., i] * b[..., i]
    return total
