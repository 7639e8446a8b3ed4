"""One state's ``(6, 9) x (9, 6)`` product (SO(3)'s constraint Gram matrix in R^9) under ``vmap``
over 1024 states, three ways: ``@`` (a batched ``dot_general``), an unrolled sum of outer
products and a broadcast multiply with a sum; with the
states stored last (as the general loop's chunks) and first. Medians of 200 calls, ns per state.

``python bench/small_products.py``
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_enable_async_dispatch", False)


def outer_sum(A, B):
    """``A @ B`` as the sum of the outer products of A's columns and B's rows (elementwise work)."""
    out = A[:, 0, None] * B[0][None, :]
    for k in range(1, A.shape[1]):
        out = out + A[:, k, None] * B[k][None, :]
    return out


FORMS = {
    "@ (batched dot)": lambda A, B: A @ B,
    "sum of outer products": outer_sum,
    "broadcast and sum": lambda A, B: (A[:, None, :] * B.T[None, :, :]).sum(-1),
}


def main(N: int = 1024, calls: int = 200) -> None:
    rng = np.random.default_rng(0)
    A, B = rng.standard_normal((N, 6, 9)), rng.standard_normal((N, 9, 6))
    for label, axis in (("states last", -1), ("states first", 0)):
        a, b = (jnp.asarray(np.moveaxis(x, 0, axis)) for x in (A, B))
        for name, form in FORMS.items():
            fn = jax.jit(jax.vmap(form, in_axes=axis, out_axes=axis))
            jax.block_until_ready(fn(a, b))
            times = []
            for _ in range(calls):
                t = time.perf_counter()
                jax.block_until_ready(fn(a, b))
                times.append(time.perf_counter() - t)
            print(f"{label:<13} {name:<22} {1e9 * statistics.median(times) / N:8.1f} ns per state")


if __name__ == "__main__":
    main()
