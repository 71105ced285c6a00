r"""Exact distances between categorical distributions: Cramér (:math:`\ell_2`) and Wasserstein-1.

Both CDFs are step functions, so each integral is a finite sum over the merged atoms.

References:
  Rowland, Bellemare, Dabney, Munos, Teh (2018). An Analysis of Categorical Distributional Reinforcement
  Learning. AISTATS.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.distributional._validation import Array, _check_categorical, _is_tracer

__all__ = ["cramer_distance", "wasserstein1"]


def _cdf_gaps(atoms_p, probs_p, atoms_q, probs_q):
    # both CDFs are step functions: evaluate them on the merged, sorted atoms; between two consecutive merged
    # atoms both are constant, so the integrals below are exact finite sums
    xp, pp = jnp.broadcast_arrays(atoms_p, probs_p)
    xq, pq = jnp.broadcast_arrays(atoms_q, probs_q)
    lead = jnp.broadcast_shapes(xp.shape[:-1], xq.shape[:-1])
    xp, pp = jnp.broadcast_to(xp, lead + xp.shape[-1:]), jnp.broadcast_to(pp, lead + pp.shape[-1:])
    xq, pq = jnp.broadcast_to(xq, lead + xq.shape[-1:]), jnp.broadcast_to(pq, lead + pq.shape[-1:])
    x = jnp.sort(jnp.concatenate([xp, xq], axis=-1), axis=-1)
    Fp = jnp.sum(pp[..., None, :] * (xp[..., None, :] <= x[..., :, None]), axis=-1)
    Fq = jnp.sum(pq[..., None, :] * (xq[..., None, :] <= x[..., :, None]), axis=-1)
    return (Fp - Fq)[..., :-1], jnp.diff(x, axis=-1)


def cramer_distance(atoms_p, probs_p, atoms_q, probs_q) -> Array:
    r"""The Cramér (:math:`\ell_2`) distance :math:`\big(\int (F_p(x) - F_q(x))^2\,dx\big)^{1/2}` between two categoricals.

    Exact: both CDFs are step functions, so the integral is a finite sum over the merged atoms. (Some
    papers call the square of this the Cramér distance; this is its square root, a metric.)

    Args:
      atoms_p, probs_p: ``(..., J)`` the first distribution.
      atoms_q, probs_q: ``(..., L)`` the second (leading axes broadcast).

    Returns:
      ``(...)``.
    """
    return _cdf_distance("cramer_distance", atoms_p, probs_p, atoms_q, probs_q)


def wasserstein1(atoms_p, probs_p, atoms_q, probs_q) -> Array:
    r"""The Wasserstein-1 distance :math:`\int |F_p(x) - F_q(x)|\,dx` between two categoricals, exact.

    Arguments and shapes as :func:`cramer_distance`.
    """
    return _cdf_distance("wasserstein1", atoms_p, probs_p, atoms_q, probs_q)


def _cdf_distance(name: str, atoms_p, probs_p, atoms_q, probs_q) -> Array:
    atoms_p, probs_p = _check_categorical(atoms_p, probs_p, "atoms_p", "probs_p")
    atoms_q, probs_q = _check_categorical(atoms_q, probs_q, "atoms_q", "probs_q")
    if not _is_tracer(probs_p, probs_q):
        lead_p = np.broadcast_shapes(atoms_p.shape[:-1], probs_p.shape[:-1])
        lead_q = np.broadcast_shapes(atoms_q.shape[:-1], probs_q.shape[:-1])
        try:
            np.broadcast_shapes(lead_p, lead_q)
        except ValueError:
            raise ValueError(f"the leading axes of p (atoms_p, probs_p: {lead_p}) and q (atoms_q, probs_q: {lead_q}) "
                             "do not broadcast") from None
        _check_same_mass(np.asarray(probs_p), np.asarray(probs_q))
    return _cdf_integral(atoms_p, probs_p, atoms_q, probs_q, name)


# the two total masses must agree to rounding: between measures of different mass the CDF gap never closes, and
# neither integral is finite
_MASS_RTOL = 1e-9


def _check_same_mass(probs_p: np.ndarray, probs_q: np.ndarray) -> None:
    mass_p, mass_q = probs_p.sum(-1), probs_q.sum(-1)
    gap = np.abs(mass_p - mass_q)
    scale = np.maximum(1.0, np.maximum(np.abs(mass_p), np.abs(mass_q)))
    if np.any(gap > _MASS_RTOL * scale):
        worst = np.unravel_index(int(np.argmax(gap / scale)), np.shape(gap)) if np.ndim(gap) else ()
        mp, mq = np.broadcast_to(mass_p, np.shape(gap))[worst], np.broadcast_to(mass_q, np.shape(gap))[worst]
        raise ValueError(f"probs_p and probs_q must have the same total mass (each a distribution sums to 1), got "
                         f"{float(mp):.12g} and {float(mq):.12g}{' at ' + str(worst) if worst else ''}; normalise them")


@functools.partial(jax.jit, static_argnums=4)
def _cdf_integral(atoms_p, probs_p, atoms_q, probs_q, name: str):
    gap, width = _cdf_gaps(atoms_p, probs_p, atoms_q, probs_q)
    if name == "cramer_distance":  # (integral of the squared gap)^(1/2)
        return jnp.sqrt(jnp.sum(width * gap**2, axis=-1))
    return jnp.sum(width * jnp.abs(gap), axis=-1)  # wasserstein1: the integral of |gap|
