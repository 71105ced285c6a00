"""Checks of the exercises over :mod:`dpgcore.tabular` (notebooks 01-03), one module per library module.

``mdp`` (Exercises 1.1, 1.2), ``gradient`` (1.3, 1.4), ``gaussian`` (2.1-2.3), ``offpolicy`` (3.1, 3.3) and
``actor_critic`` (3.2). Every check computes its reference first (from the library, by a route the student's
derivation does not take), calls the student's function on copies of the notebook's problem and of fresh
random ones (other sizes, other discounts), and names the typical mistake it recognises; no message states
the solution's formula. This module holds what they share: the problems and the typed-in discount.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from dpgcore import tabular

# Closed forms against closed forms in float64: only rounding, ~1e-13 (1e-9 leaves room for other solve orders).
EXACT = 1e-9
# the notebooks' discount: a typed-in constant instead of the gamma argument is recognised
NOTEBOOK_GAMMA = 0.9


def _problems(mdp, seed):
    """The notebook's MDP (if given) and two fresh random ones (other sizes and discounts), with random actions."""
    rng = np.random.default_rng(seed)
    problems = []
    if mdp is not None:
        problems.append((mdp, rng.normal(size=(mdp.n_states, mdp.action_dim))))
    for n, m, gamma in [(4, 1, 0.8), (7, 2, 0.95)]:
        fresh = tabular.random_mdp(seed=int(rng.integers(1 << 30)), n_states=n, action_dim=m, gamma=gamma)
        problems.append((fresh, rng.normal(size=(n, m))))
    return problems


def _state_component(index):
    return f"state {index[0]}, component {index[1]}"


def _resolvent(P, gamma, b, transpose=False):
    return np.asarray(tabular.resolvent_solve(jnp.asarray(P), gamma, jnp.asarray(b), transpose))


def _typed_gamma(problem) -> bool:
    return abs(problem.gamma - NOTEBOOK_GAMMA) > 1e-12
