"""Pad-to-chunks, then map or scan: the one way this library bounds memory over a long axis.

Every chunked computation here (model scoring over grasps, the planner's views, obstacles and
scenes) pads its leading axis to a multiple of the chunk size, reshapes to [chunks, chunk, ...],
runs `lax.map` / `lax.scan` (or `nn.scan`) over the chunks and drops the padded rows again. The
padding rows are real array entries, so they carry a mask (False there) for computations that
reduce over the chunk.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import lax


def num_chunks(n: int, chunk: int) -> int:
    """ceil(n / chunk) for static ints, chunk >= 1."""
    if chunk < 1:
        raise ValueError(f"chunk: expected >= 1, got {chunk}")
    return -(-n // chunk)


def to_chunks(xs, chunk: int, fill=0, strided: bool = False):
    """Pads the leading axis of every leaf to a multiple of `chunk` and splits it.

    Args:
      xs: a pytree of arrays sharing a leading axis of size n.
      chunk: static chunk size >= 1.
      fill: value of the padded rows (a scalar, used for every leaf).
      strided: chunk i holds rows i, i + n_chunks, i + 2 n_chunks, ... instead of a contiguous
        block. When the leading axis is sharded in contiguous blocks over devices, every strided
        chunk then spans all devices, so a `lax.map` over chunks keeps them all busy.

    Returns:
      (chunked, valid): the pytree with leaves [n_chunks, chunk, ...] and a [n_chunks, chunk] bool
      mask that is False on the padded rows.
    """
    leaves = jax.tree.leaves(xs)
    n = leaves[0].shape[0]
    nc = num_chunks(n, chunk)
    pad = nc * chunk - n

    def split(x, value=fill):
        x = jnp.asarray(x)
        if pad:
            x = jnp.concatenate([x, jnp.full((pad,) + x.shape[1:], value, x.dtype)])
        if strided:
            return x.reshape((chunk, nc) + x.shape[1:]).swapaxes(0, 1)
        return x.reshape((nc, chunk) + x.shape[1:])

    valid = split(jnp.ones((n,), bool), False)
    return jax.tree.map(split, xs), valid


def from_chunks(ys, n: int, strided: bool = False):
    """Inverse of `to_chunks` on outputs: [n_chunks, chunk, ...] leaves -> their first n rows."""
    if strided:
        ys = jax.tree.map(lambda y: y.swapaxes(0, 1), ys)
    return jax.tree.map(lambda y: y.reshape((-1,) + y.shape[2:])[:n], ys)


def chunked_map(fn: Callable, xs, chunk: int, fill=0, strided: bool = False):
    """`fn` applied to `chunk` rows of `xs` at a time (`lax.map` over chunks), rows concatenated.

    Memory is that of one `fn(chunk rows)` call, not of all n rows. `fn` maps a pytree of
    [chunk, ...] leaves to a pytree of [chunk, ...] leaves, row by row (padded rows, filled with
    `fill`, are computed and dropped, so `fn` must not mix rows). When n <= chunk, `fn` runs once
    on the unpadded rows.

    Args:
      fn: row-wise function of a pytree of [c, ...] arrays.
      xs: pytree of arrays with a common leading axis n >= 1.
      chunk: static chunk size >= 1.
      fill: value of the padding rows.
      strided: interleaved chunks (see `to_chunks`).

    Returns:
      The pytree `fn` returns, with leading axis n.
    """
    n = jax.tree.leaves(xs)[0].shape[0]
    if n <= chunk:
        return fn(xs)
    chunked, _ = to_chunks(xs, chunk, fill, strided)
    return from_chunks(lax.map(fn, chunked), n, strided)
