"""The argument checks of :mod:`dpgcore.constraints`: points ``(2,)`` or ``(B, 2)``, the Reacher set, iteration counts.

Each door of the package calls these once, before any work; a jax tracer (under ``jax.grad`` or ``jit``, as the rl
actor's projection layer runs) only has its shape checked.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import (
    _float64,  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
    _validate,
)

Array = jax.Array

# |x| beyond this and the squared norm |x|^2 overflows float64: no distance to the set has a meaning there
_MAX_ENTRY = 1e150


def _check_points(x, name: str) -> Array:
    if isinstance(x, jax.core.Tracer):
        if x.ndim not in (1, 2) or x.shape[-1:] != (2,):
            raise ValueError(f"{name} must have shape (2,) or (B, 2), got {x.shape}")
        return x
    keep32 = getattr(x, "dtype", None) == np.float32  # float32 in (the rl actor), float32 out
    arr = _check_entries(x, name)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 2:
        fix = f"; did you pass {name}.T?" if arr.ndim == 2 and arr.shape[0] == 2 else ""
        raise ValueError(f"{name} must have shape (2,) or (B, 2), got {arr.shape}{fix}")
    return jnp.asarray(arr.astype(np.float32) if keep32 else arr)


def _check_one_point(x, name: str) -> Array:
    x = _check_points(x, name)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one point of shape (2,), got {x.shape}")
    return x


def _check_entries(x, name: str, what: str = "points") -> np.ndarray:
    """``x`` as a finite float64 array of at least one dimension whose squares do not overflow (a jax tracer, under
    ``jax.grad`` or ``jit``, only has its number of dimensions checked)."""
    arr = _validate.array(x, name, what=what)
    if isinstance(arr, jax.core.Tracer):
        if arr.ndim == 0:
            raise ValueError(f"{name} must be an array of {what} with at least one dimension, got a scalar")
        return arr
    if arr.ndim == 0:
        raise ValueError(f"{name} must be an array of {what} with at least one dimension, got a scalar {float(arr)}")
    big = np.abs(arr) > _MAX_ENTRY
    if big.any():
        raise ValueError(f"{name} has entries up to {float(np.max(np.abs(arr))):.3g} in magnitude, beyond {_MAX_ENTRY:g}, "
                         "where the squared norm overflows float64; rescale it")
    return arr


def _check_reacher_set(slab, radius2) -> tuple[float, float]:
    slab = _validate.real(slab, "slab", low=0.0, low_open=True, what="half-width, |x1 + x2| <= slab")
    radius2 = _validate.real(radius2, "radius2", low=0.0, low_open=True, what="squared radius, x1^2 + x2^2 <= radius2")
    if not slab * slab < 2.0 * radius2:
        raise ValueError(
            f"the slab |x1 + x2| <= {slab} does not cut the disk of radius^2 {radius2} (needs slab^2 < 2 radius2); "
            "the set is then the disk: use project_ball(x, sqrt(radius2))"
        )
    return slab, radius2


def _check_steps(n_steps) -> int:
    """A number of iterations >= 1, priced (the path is returned: ``(n_steps + 1, 2)``)."""
    n_steps = _validate.count(n_steps, "n_steps", what="iterations")
    _validate.fits(2 * (n_steps + 1), "n_steps", n_steps, "the path of iterates")
    _validate.work(_SECONDS_PER_STEP * n_steps, "n_steps", n_steps, "the iterations")
    return n_steps


def _check_rate(learning_rate) -> float:
    return _validate.real(learning_rate, "learning_rate", low=0.0, low_open=True, what="step size")


# one iteration of a compiled scan on one point: a few microseconds; priced high so the estimate is not optimistic
_SECONDS_PER_STEP = 2e-5


def _check_bound(bound, name: str, shape: tuple) -> np.ndarray:
    """A box's bound: no NaN (an infinite bound is a half-open box), broadcasting to the points' ``shape``."""
    arr = _validate.array(bound, name, finite=False, what="bounds of the box")
    if np.isnan(arr).any():
        raise ValueError(f"{name} must hold no NaN (an infinite bound is allowed), got {arr}")
    try:
        ok = np.broadcast_shapes(arr.shape, tuple(shape)) == tuple(shape)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name} of shape {arr.shape} must broadcast to the shape of x, {tuple(shape)}")
    return arr
