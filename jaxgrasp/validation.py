"""Input validation: the checks every public entry point runs, public for users' own entry points.

Shape and dtype checks use static shapes, so they run at trace time inside `jit` too. Value checks
(NaN, all-masked, too few valid points) need concrete values: they run only when the array is not a
tracer, i.e. at eager call sites, and are skipped silently under `jit`/`vmap`, where the functions'
documented fallbacks apply instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["check_array", "check_finite", "check_mask", "check_points", "check_positive_int",
           "check_range", "is_concrete"]


def is_concrete(x) -> bool:
    """True when `x` holds values (not a tracer), so value checks can run."""
    return not isinstance(x, jax.core.Tracer)


def _shape_str(shape: Sequence[int | None]) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


def check_array(
    name: str,
    x,
    shape: Sequence[int | None],
    kind: str = "float",
) -> jax.Array:
    """Converts `x` to a jax array and checks its rank, static shape and dtype kind.

    Args:
      name: argument name used in the error message.
      x: array-like.
      shape: expected shape; `None` entries match any size.
      kind: 'float' (any floating dtype, cast to float32), 'int' (integer, cast to int32),
        'bool' (bool only) or 'any'.

    Returns:
      The array, float32 / int32 / bool as requested.

    Raises:
      ValueError: naming `name`, the shape or dtype it got and what was expected.
    """
    # Host data is checked and cast on the host: a device cast per new shape would compile (a
    # benchmark build scores clouds of a new size every call).
    host = not isinstance(x, jax.Array)
    try:
        arr = np.asarray(x) if host else x
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"{name}: expected an array of shape {_shape_str(shape)}, got {type(x).__name__}"
        ) from err
    if host and arr.dtype == object:
        raise ValueError(
            f"{name}: expected an array of shape {_shape_str(shape)}, got {type(x).__name__}"
        )
    xp = np if host else jnp
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ValueError(f"{name}: expected shape {_shape_str(shape)}, got {list(arr.shape)}")
    dt = arr.dtype
    if kind == "float":
        if not jnp.issubdtype(dt, jnp.floating):
            raise ValueError(f"{name}: expected a floating dtype, got {dt}")
        arr = arr.astype(xp.float32)
    elif kind == "int":
        if not jnp.issubdtype(dt, jnp.integer):
            raise ValueError(f"{name}: expected an integer dtype, got {dt}")
        arr = arr.astype(xp.int32)
    elif kind == "bool":
        if dt != jnp.bool_:
            raise ValueError(f"{name}: expected dtype bool (True = real point), got {dt}")
    return jax.device_put(arr) if host else arr


def check_finite(name: str, x: jax.Array, mask: jax.Array | None = None) -> None:
    """Raises ValueError when a (valid) entry of `x` is NaN or inf; no-op on tracers."""
    if not (is_concrete(x) and (mask is None or is_concrete(mask))):
        return
    values = np.asarray(x)
    bad = ~np.isfinite(values)
    if mask is not None:
        m = np.asarray(mask)
        bad &= m.reshape(m.shape + (1,) * (values.ndim - m.ndim))
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: contains NaN or inf (first at index {first})")


def check_mask(name: str, mask, n: int, min_valid: int = 1, what: str = "point",
               points_name: str = "points") -> jax.Array:
    """Returns a bool mask of shape [n] (all True when `mask` is None) and checks its count.

    Without a mask the count is the static `n`, so that check runs under `jit` too and names
    `points_name` (the array the mask would cover).

    Raises:
      ValueError: wrong shape/dtype, or fewer than `min_valid` valid entries (with a mask: only
        when it is concrete).
    """
    if mask is None:
        if n < min_valid:
            raise ValueError(f"{points_name}: holds {n} {what}(s); need at least {min_valid}")
        return jnp.ones((n,), bool)
    mask = check_array(name, mask, (n,), kind="bool")
    if is_concrete(mask):
        count = int(np.asarray(mask).sum())
        if count < min_valid:
            detail = "all entries are masked" if count == 0 else f"only {count} valid"
            raise ValueError(f"{name}: {detail}; need at least {min_valid} valid {what}(s)")
    return mask


def check_points(name: str, points, n: int | None = None) -> jax.Array:
    """Checks a cloud `[N, 3]` float (N = n when given) and returns it as float32."""
    return check_array(name, points, (n, 3), kind="float")


def check_positive_int(name: str, value, maximum: int | None = None) -> int:
    """Checks a static positive Python int, optionally at most `maximum`."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected a positive Python int (static), got {value!r}")
    if value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name}: {value} is larger than the {maximum} available")
    return int(value)


def _bound(value) -> str:
    """A bound as written: integers in full (2**19 as 524288), other numbers by `:g`."""
    return str(int(value)) if isinstance(value, (int, np.integer)) else f"{value:g}"


def _interval(low, high, low_open: bool, high_open: bool, integer: bool) -> str:
    kind = "an integer" if integer else "a number"
    lo, hi = _bound(low) if low is not None else None, _bound(high) if high is not None else None
    if low is not None and high is not None:
        return f"{kind} in {'(' if low_open else '['}{lo}, {hi}{')' if high_open else ']'}"
    if low is not None:
        return f"{kind} {'>' if low_open else '>='} {lo}"
    if high is not None:
        return f"{kind} {'<' if high_open else '<='} {hi}"
    return f"a finite {'integer' if integer else 'number'}"


def check_range(name: str, value, low=None, high=None, *, low_open: bool = False,
                high_open: bool = False, integer: bool = False, allow_inf: bool = False) -> None:
    """The one range rule of every config and setting: `value` (a number or an array of them,
    every entry checked) lies in the interval, is not NaN, is finite unless `allow_inf`, and is an
    integer when `integer`; a bool is never a number here. Traced values are skipped.

    Args:
      name: what the message names, e.g. 'PlannerConfig.w1', 'model.num_points' or '--episodes'.
      value: the value to check.
      low, high: the bounds (None: unbounded on that side); `low_open` / `high_open` exclude them.

    Raises:
      ValueError: `name: expected <interval>, got <value>`.
    """
    if not is_concrete(value):
        return
    expected = _interval(low, high, low_open, high_open, integer)
    if isinstance(value, (bool, np.bool_)) or (
            integer and not isinstance(value, (int, np.integer))):
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    if np.ndim(value) and np.asarray(value).dtype == bool:
        raise ValueError(f"{name}: expected {expected}, got a bool array")
    try:
        values = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float64
        raise ValueError(f"{name}: expected {expected}, got {value!r:.80}") from None
    bad = np.isnan(values)
    if not allow_inf:
        bad |= np.isinf(values)
    if low is not None:
        bad |= (values <= low) if low_open else (values < low)
    if high is not None:
        bad |= (values >= high) if high_open else (values > high)
    if bad.any():
        shown = value if np.ndim(value) == 0 and isinstance(value, (int, float)) else values[bad][0]
        raise ValueError(
            f"{name}: expected {expected}, got {float(shown):g}"
            if not isinstance(shown, int)
            else f"{name}: expected {expected}, got {shown}"
        )
