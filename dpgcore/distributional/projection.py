r"""Categorical supports and the Cramér projection onto them.

A categorical critic keeps :math:`K` probabilities on a fixed, uniform support :math:`z_1 < \dots < z_K`;
:func:`categorical_projection` maps any categorical onto it with the triangle kernel, the orthogonal projection
in the Cramér (:math:`\ell_2`) distance.

References:
  Bellemare, Dabney, Munos (2017). A Distributional Perspective on Reinforcement Learning. ICML.
  Rowland, Bellemare, Dabney, Munos, Teh (2018). An Analysis of Categorical Distributional Reinforcement
  Learning. AISTATS, section 3.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate
from dpgcore.distributional._validation import (
    Array,
    _check_categorical,
    _check_probs_entries,
    _check_support,
    _is_tracer,
)

__all__ = ["categorical_support", "categorical_projection", "categorical_mean"]


def categorical_support(v_min, v_max, n_atoms: int) -> Array:
    r"""The uniform support :math:`z_k = v_{\min} + k\,\Delta z`, :math:`\Delta z = (v_{\max} - v_{\min})/(K - 1)`.

    Returns:
      ``(n_atoms,)`` float64, first atom ``v_min``, last ``v_max``.

    Raises:
      ValueError: if ``v_min >= v_max``, either is not finite, or ``n_atoms < 2``.
    """
    v_min = _validate.real(v_min, "v_min")
    v_max = _validate.real(v_max, "v_max")
    if not v_max > v_min:
        raise ValueError(f"the support needs v_min < v_max, got v_min = {v_min}, v_max = {v_max}; swap them?")
    if isinstance(n_atoms, float):  # an integral float (51.0) is a typo for an int, not a number of atoms
        raise ValueError(f"n_atoms must be an integer >= 2, got {n_atoms!r}")
    n_atoms = _validate.count(n_atoms, "n_atoms", 2, what="atoms of the support")
    _validate.fits(n_atoms, "n_atoms", n_atoms, "the support")
    if not np.all(np.diff(v_min + (v_max - v_min) / (n_atoms - 1) * np.arange(min(n_atoms, 3))) > 0):
        raise ValueError(f"n_atoms={n_atoms} atoms between v_min = {v_min} and v_max = {v_max} are closer than float64 "
                         "can tell apart; use fewer atoms or a wider support")
    return v_min + (v_max - v_min) / (n_atoms - 1) * jnp.arange(n_atoms, dtype=jnp.float64)


def categorical_projection(atoms, probs, support) -> Array:
    r"""Project any categorical :math:`\sum_j p_j \delta_{x_j}` onto the support, in the triangle-kernel form.

    .. math::
        (\Pi p)_k = \sum_j p_j \left[1 - \frac{|\,\mathrm{clip}(x_j, z_1, z_K) - z_k|}{\Delta z}\right]_+

    Each atom's mass is split between its two neighbours in proportion to closeness, after clipping it into
    the support. Inside :math:`[z_1, z_K]` it keeps the mass and the mean exactly, and an atom that lands
    exactly on :math:`z_k` gives all its mass to :math:`z_k` (the floor/ceil form of C51 loses it there).
    It is the orthogonal projection in the Cramér distance onto distributions on the support.

    Args:
      atoms: ``(..., J)`` source locations (any values).
      probs: ``(..., J)`` their probabilities (broadcast against ``atoms``).
      support: ``(K,)`` uniform, from :func:`categorical_support`.

    Returns:
      ``(..., K)``.

    Raises:
      ValueError: mismatched last axes, non-finite entries, a non-uniform support.

    References:
      Rowland et al. (2018), An Analysis of Categorical Distributional RL, section 3 and Proposition 1.
    """
    support = _check_support(support)
    atoms, probs = _check_categorical(atoms, probs, "atoms", "probs")
    return _project_jit(atoms, probs, support)


def _project(atoms: Array, probs: Array, support: Array) -> Array:
    v_min, v_max = support[0], support[-1]
    dz = (v_max - v_min) / (support.shape[0] - 1)
    # position in units of the spacing, so the weights sum to 1 and keep the mean to rounding
    b = (jnp.clip(atoms, v_min, v_max) - v_min) / dz
    k = jnp.arange(support.shape[0], dtype=b.dtype)
    weights = jnp.maximum(0.0, 1.0 - jnp.abs(b[..., :, None] - k))  # (..., J, K)
    return jnp.einsum("...j,...jk->...k", probs, weights)


_project_jit = jax.jit(_project)  # one compiled call per shape instead of an eager dispatch per operation


def categorical_mean(support, probs) -> Array:
    r""":math:`\sum_k z_k p_k`, over the last axis of ``probs`` (``(..., K)`` -> ``(...)``).

    Raises:
      ValueError: ``support`` not a finite ``(K,)`` array, ``probs`` not finite, negative, or without a last axis of ``K``.
    """
    if _is_tracer(support, probs):
        return jnp.asarray(probs) @ jnp.asarray(support)
    z = _validate.array(support, "support", ndim=1, shape_text="(n_atoms,)", what="the atoms")
    p = _validate.array(probs, "probs", what="probabilities on the support")
    if p.ndim == 0 or p.shape[-1] != z.shape[0]:
        raise ValueError(f"probs must have shape (..., n_atoms) = (..., {z.shape[0]}), one probability per atom of the "
                         f"support, got {p.shape}")
    _check_probs_entries(p, "probs")
    mean = p @ z
    if not np.all(np.isfinite(mean)):
        raise ValueError(f"the mean of probs on support overflows float64 (|atoms| up to {np.max(np.abs(z)):.3g}); "
                         "rescale the support")
    return jnp.asarray(mean)
