"""Input checks shared by the distributional modules: a uniform support, a categorical's atoms and probabilities."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import dpgcore._float64  # noqa: F401  (theory in float64)
from dpgcore import _validate

Array = jax.Array


def _is_tracer(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


def _check_support(support, name: str = "support") -> Array:
    if _is_tracer(support):
        return support
    raw = support if _validate._is_array(support) else None
    z = _validate.array(support, name, ndim=1, shape_text="(n_atoms,)", what="the atoms of a categorical support",
                        fix="build it with categorical_support(v_min, v_max, n_atoms)")
    if z.shape[0] < 2:
        raise ValueError(f"{name} must hold at least 2 atoms, got shape {z.shape}; build it with categorical_support")
    dz = np.diff(z)
    # a float32 grid (the deep-RL critic's) is uniform only to float32 rounding of its largest atom
    dtype = getattr(raw, "dtype", np.dtype(np.float64))
    eps = np.finfo(dtype).eps if np.issubdtype(dtype, np.floating) else np.finfo(np.float64).eps
    if not np.all(dz > 0) or np.max(np.abs(dz - dz.mean())) > 64 * eps * max(1.0, float(np.max(np.abs(z)))):
        raise ValueError(
            f"{name} must be increasing and uniformly spaced, got spacings from {dz.min():.6g} to {dz.max():.6g}; "
            "build it with categorical_support(v_min, v_max, n_atoms)"
        )
    return jnp.asarray(z)


# probabilities a little below 0 are rounding (a fixed point computed through CDF differences); more is a mistake
_NEGATIVE_SLACK = 1e-9


def _check_probs_entries(p: np.ndarray, name: str) -> None:
    low = float(p.min()) if p.size else 0.0
    if low < -_NEGATIVE_SLACK:
        first = tuple(int(i) for i in np.argwhere(p < -_NEGATIVE_SLACK)[0])
        raise ValueError(f"{name} must hold probabilities >= 0, got {p[first]} at index {first}")


def _check_categorical(atoms, probs, atoms_name: str, probs_name: str):
    """``(atoms, probs)`` of a categorical ``(..., J)``: finite atoms, probabilities >= 0, one per atom."""
    if _is_tracer(atoms, probs):
        return jnp.asarray(atoms), jnp.asarray(probs)
    x = _validate.array(atoms, atoms_name, what="the atoms of a categorical")
    p = _validate.array(probs, probs_name, what="the probabilities of a categorical")
    for name, arr in ((atoms_name, x), (probs_name, p)):
        if arr.ndim == 0 or arr.shape[-1] == 0:
            raise ValueError(f"{name} must have a last axis of at least one atom, (..., J), got shape {arr.shape}")
    if x.shape[-1] != p.shape[-1]:
        raise ValueError(f"{probs_name} must have the same last axis as {atoms_name} (one probability per atom), got "
                         f"shapes {p.shape} and {x.shape}")
    try:
        np.broadcast_shapes(x.shape, p.shape)
    except ValueError:
        raise ValueError(f"{atoms_name} {x.shape} and {probs_name} {p.shape} do not broadcast over their leading axes") from None
    _check_probs_entries(p, probs_name)
    return jnp.asarray(x), jnp.asarray(p)
