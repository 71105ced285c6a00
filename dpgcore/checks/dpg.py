"""Checks for notebooks 01 and 03: the DPG theorem and off-policy DPG (notebook 02's are in :mod:`dpgcore.checks.gaussian`).

Every check computes its reference first (from the library, by a route the
student's derivation does not take), calls the student's function on copies
of the notebook's problem and of fresh random ones (other sizes, other
discounts), and names the typical mistake it recognises; no message states
the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import tabular
from dpgcore.checks._base import call_on_copies, compare, diagnose, passed

__all__ = [
    "action_value_gradient",
    "state_visitation",
    "assemble_dpg",
    "value_gradient",
    "dropped_term",
    "compatible_weights",
    "offpolicy_dpg",
]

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


# ---------------------------------------------------------------- notebook 01


def _dqda_parts(p, gamma, actions, V):
    """grad_a r and the dynamics term (with its discount) of grad_a Q, and the latter without the normaliser."""
    reward = -p["curvature"] * (actions - p["target"])
    dynamics = np.zeros_like(actions)
    no_normaliser = np.zeros_like(actions)
    for s in range(actions.shape[0]):
        z = p["W"][s] @ actions[s] + p["z"][s]
        e = np.exp(z - z.max())
        prob = e / e.sum()
        dynamics[s] = ((np.diag(prob) - np.outer(prob, prob)) @ p["W"][s]).T @ V
        no_normaliser[s] = (np.diag(prob) @ p["W"][s]).T @ V
    return reward, gamma * dynamics, gamma * no_normaliser


def action_value_gradient(student_fn, mdp=None, seed: int = 1) -> None:
    """Exercise 1.1: ``student_fn(params, gamma, actions, V)`` is grad_a Q(s, a) at a = actions[s], ``(n, m)``."""
    label = "1.1"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        if problem.params is None:
            continue
        p, gamma = problem.params, problem.gamma
        ev = tabular.exact_evaluation(problem, actions)
        V, expected = np.asarray(ev.V), np.asarray(ev.dqda)
        reward, dynamics, no_normaliser = _dqda_parts(p, gamma, actions, V)
        typed = _dqda_parts(p, NOTEBOOK_GAMMA, actions, V)
        yours = call_on_copies(label, student_fn, p, gamma, actions, V, names=["params", "gamma", "actions", "V"])
        hint = diagnose(yours, expected, [
            (reward, "You have only the reward's gradient: the action also steers the next state, whose value "
                     "is V (Hint 2)."),
            (dynamics, "You have only the dynamics term: add the reward's gradient."),
            (reward + dynamics / gamma, "The dynamics term is missing its discount."),
            (-reward + dynamics, "The reward's gradient has the wrong sign: r falls as a moves away from its target."),
            (reward + no_normaliser, "Your dP/da keeps only the j = k case of the softmax Jacobian (Exercise 0.3)."),
            (reward - dynamics, "The dynamics term has the wrong sign: moving probability towards a state with a high "
                                "V raises Q."),
            (reward / p["curvature"] + dynamics, "The reward's gradient lost its curvature factor."),
            (reward + dynamics * gamma, "The dynamics term is discounted twice: V is already the value from the next "
                                        "state on, so one gamma."),
            *([(typed[0] + typed[1], "You typed in the notebook's gamma = 0.9: use the gamma argument (the check "
                                     "uses other discounts).")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Differentiate the one-step Bellman expression with V held fixed (Hint 1). ")
        worst = max(worst, compare(label, f"grad_a Q on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=_state_component))
    passed(label, worst)


def state_visitation(student_fn, mdp=None, seed: int = 2) -> None:
    """Exercise 1.2: ``student_fn(P, mu0, gamma)`` is the normalised discounted visitation ``(n,)``."""
    label = "1.2"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        P, mu0, gamma = np.asarray(ev.P), np.asarray(problem.mu0), problem.gamma
        expected = np.asarray(ev.d)
        yours = call_on_copies(label, student_fn, P, mu0, gamma, names=["P", "mu0", "gamma"])
        y_sum = float(np.sum(yours)) if np.shape(yours) == expected.shape else float("nan")
        hint = diagnose(yours, expected, [
            (expected / (1 - gamma), f"Yours sums to {y_sum:.4g} = 1/(1 - gamma): these are discounted state counts "
                                     "rho; normalise them to a distribution."),
            ((1 - gamma) * _resolvent(P, gamma, mu0), "You propagated mu0 against the arrows: P[s, s'] moves mass "
                                                      "from s to s', so a distribution is a row vector multiplied "
                                                      "from the left."),
            (mu0, "You returned mu0, the distribution at t = 0 only: d averages over all times, discounted."),
            (P.T @ mu0, "You moved mu0 one step: d averages over all times, discounted."),
            ((1 - gamma) * mu0 + gamma * P.T @ mu0, "You kept the first two terms of the series: d sums over all times."),
            (lambda: (1 - gamma) * _resolvent(P, gamma**2, mu0, transpose=True), "The discount of step t is gamma^t: you "
                                                                                "squared it."),
            *([((1 - NOTEBOOK_GAMMA) * _resolvent(P, NOTEBOOK_GAMMA, mu0, transpose=True),
                "You typed in the notebook's gamma = 0.9: use the gamma argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Write d as a discounted sum over time and sum the geometric series (Hint 1). ")
        worst = max(worst, compare(label, f"visitation d on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=lambda i: f"state {i[0]}"))
    passed(label, worst)


def assemble_dpg(student_fn, mdp=None, seed: int = 3) -> None:
    """Exercise 1.3: ``student_fn(d, dqda, gamma)`` is the DPG of a table policy, ``(n, m)``."""
    label = "1.3"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        d, dqda, gamma = np.asarray(ev.d), np.asarray(ev.dqda), problem.gamma
        expected = np.asarray(tabular.dpg_gradient(problem, actions))
        yours = call_on_copies(label, student_fn, d, dqda, gamma, names=["d", "dqda", "gamma"])
        hint = diagnose(yours, expected, [
            (d[:, None] * dqda, "You used d as the state weights, but d is normalised: the theorem weights by the "
                                "discounted counts rho (notation box)."),
            ((1 - gamma) * d[:, None] * dqda, "You normalised twice: d is already a distribution, and the theorem "
                                              "needs the discounted counts rho."),
            (dqda / (1 - gamma), "You left out the state weights: states the policy rarely visits count less."),
            (d / (1 - gamma), "You returned the state weights alone, one number per state: weight each state's row of "
                              "dqda (d[:, None] broadcasts over the action components)."),
            (np.sum(d[:, None] * dqda / (1 - gamma), axis=1), "You summed over the action components: weight each "
                                                              "state's row of dqda, d[:, None], and keep its m entries."),
            (np.sum(d[:, None] * dqda / (1 - gamma), axis=0), "You summed over states: a table policy has one "
                                                              "parameter row per state, so the gradient is (n, m)."),
            *([(d[:, None] * dqda / (1 - NOTEBOOK_GAMMA), "You typed in the notebook's gamma = 0.9: use the gamma "
                                                          "argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="For a table policy the policy's Jacobian is the identity; weight each state (Hint 1). ")
        worst = max(worst, compare(label, f"DPG on a {problem.n_states}-state MDP, gamma = {gamma}", yours, expected,
                                   EXACT, hint, describe=_state_component))
    passed(label, worst)


def _traced_value(problem, actions):
    """V^mu by a jax linear solve (differentiable in the actions)."""
    states = jnp.arange(problem.n_states)
    P = jax.vmap(problem.transition)(states, actions)
    r = jax.vmap(problem.reward)(states, actions)
    return tabular.resolvent_solve(P, problem.gamma, r)


def _policy_problem(problem, rng, k_features=3):
    """A tanh-linear policy on random features, its parameters, its evaluation and its Jacobians ``(n, m, k m)``."""
    n, m = problem.n_states, problem.action_dim
    policy = tabular.tanh_linear_policy(rng.normal(size=(n, k_features)), scale=2.0)
    theta = rng.normal(size=(k_features, m))
    flat = lambda t: policy(t.reshape(k_features, m))  # noqa: E731
    jac = np.asarray(jax.jacobian(flat)(jnp.asarray(theta).reshape(-1)))
    ev = tabular.exact_evaluation(problem, flat(jnp.asarray(theta).reshape(-1)))
    return flat, theta.reshape(-1), jac, ev


def value_gradient(student_fn, mdp=None, seed: int = 8) -> None:
    """Exercise 1.4: ``student_fn(P, dqda, jacobians, gamma)`` is grad_theta V^mu, ``(n, k)``, from its Bellman equation."""
    label = "1.4"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        flat, theta, jac, ev = _policy_problem(problem, rng)
        gamma = problem.gamma
        # the reference differentiates V itself, through its linear solve: not the student's route
        expected = np.asarray(jax.jit(jax.jacfwd(lambda t: _traced_value(problem, flat(t))))(jnp.asarray(theta)))
        P, dqda = np.asarray(ev.P), np.asarray(ev.dqda)
        g = np.einsum("smk,sm->sk", jac, dqda)
        yours = call_on_copies(label, student_fn, P, dqda, jac, gamma, names=["P", "dqda", "jacobians", "gamma"])
        hint = diagnose(yours, expected, [
            (g, "You have only the first step, the change of today's action: V(s) also moves because the policy "
                "changes the values of the states that follow (Hint 1)."),
            (_resolvent(P, gamma, g, transpose=True), "You propagated against the arrows: row s of the equation "
                                                      "collects the next states of s, through row s of P."),
            (gamma * _resolvent(P, gamma, P @ g), "You started the sum one step late: the first action's change "
                                                  "counts at t = 0 without discount."),
            (lambda: _resolvent(P, 1.0, g), "The discount is missing from the recursion."),
            (-_resolvent(P, gamma, g), "The sign is flipped: the recursion adds the discounted next values."),
            ((1 - gamma) * _resolvent(P, gamma, g), "You normalised the sum by (1 - gamma): grad_theta V is a plain "
                                                    "discounted sum over time."),
            (gamma * _resolvent(P, gamma, g), "The first step counts at t = 0 without discount."),
            (g + gamma * P @ g, "You kept the first two steps of the recursion: V's gradient sums over all times."),
            *([(_resolvent(P, NOTEBOOK_GAMMA, g), "You typed in the notebook's gamma = 0.9: use the gamma "
                                                  "argument.")] if _typed_gamma(problem) else []),
        ], 1e-8, pointer="Differentiate V(s) = Q(s, mu(s)) in theta and find the Bellman equation it satisfies "
                   "(Hints 1 and 2). ")
        worst = max(worst, compare(label, f"grad_theta V on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, 1e-8, hint, describe=lambda i: f"state {i[0]}, parameter {i[1]}"))
    passed(label, worst)


# ---------------------------------------------------------------- notebook 03


def dropped_term(student_fn, mdp=None, seed: int = 6) -> None:
    """Exercise 3.1: ``student_fn(P, dqda, d_beta, gamma)`` is the term off-policy DPG drops, ``(n, m)``."""
    label = "3.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        d_beta = rng.dirichlet(np.ones(problem.n_states))
        parts = tabular.offpolicy_gradients(problem, actions, d_beta)
        P, dqda, gamma = np.asarray(ev.P), np.asarray(ev.dqda), problem.gamma
        expected = np.asarray(parts.dropped)
        yours = call_on_copies(label, student_fn, P, dqda, d_beta, gamma, names=["P", "dqda", "d_beta", "gamma"])
        hint = diagnose(yours, expected, [
            (np.asarray(parts.true), "This is the whole gradient of J_beta: the dropped term holds the first "
                                     "action fixed, so the policy acts from the next step on."),
            (np.asarray(parts.approximation), "This is the off-policy DPG, the term that is kept."),
            (expected / gamma, "The discount of the first transition is missing."),
            (-expected, "The sign is flipped: the dropped term is the whole gradient minus the kept one."),
            ((1 - gamma) * expected, "You normalised by (1 - gamma): the dropped term is a plain discounted sum."),
            (gamma * expected, "One discount too many: the first transition is discounted once."),
            ((gamma * _resolvent(P, gamma, P @ d_beta))[:, None] * dqda,
             "You propagated d_beta against the arrows: it is a row vector, multiplied by P from the left."),
            *([((NOTEBOOK_GAMMA * _resolvent(P, NOTEBOOK_GAMMA, P.T @ d_beta, transpose=True))[:, None] * dqda,
                "You typed in the notebook's gamma = 0.9: use the gamma argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Differentiate Q(s, a) in theta with a held fixed and reuse Exercise 1.4's recursion (Hints 1 "
                   "and 2). ")
        worst = max(worst, compare(label, f"dropped term on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=_state_component))
    passed(label, worst)


def compatible_weights(student_fn, mdp=None, seed: int = 7) -> None:
    """Exercise 3.2: ``student_fn(jacobians, d, dqda)`` is the compatible critic's least-squares ``w``, ``(k,)``."""
    label = "3.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        n, m = problem.n_states, problem.action_dim
        k = 3
        policy = tabular.tanh_linear_policy(rng.normal(size=(n, k)), scale=2.0)
        theta = rng.normal(size=(k, m))
        critic = tabular.compatible_critic(problem, policy, theta)
        ev = tabular.exact_evaluation(problem, policy(jnp.asarray(theta)))
        jac = np.asarray(jax.jacobian(lambda t: policy(t.reshape(k, m)))(jnp.asarray(theta).reshape(-1)))
        d, dqda = np.asarray(ev.d), np.asarray(ev.dqda)
        expected = np.asarray(critic.w)
        X, y = jac.reshape(n * m, -1), dqda.reshape(-1)
        rows = np.repeat(d, m)
        yours = call_on_copies(label, student_fn, jac, d, dqda, names=["jacobians", "d", "dqda"])
        hint = diagnose(yours, expected, [
            (np.linalg.lstsq(X, y, rcond=None)[0], "You solved the unweighted least squares: weight each state's "
                                                   "equations by how often it is visited."),
            (np.linalg.lstsq(rows[:, None] * X, rows * y, rcond=None)[0],
             "You scaled each state's rows by d(s) inside a least-squares solve, which weights the squared error by "
             "d(s)^2: scale by the square root, or solve the normal equations."),
            (np.einsum("s,smk,sm->k", d, jac, dqda), "This is the right-hand side of the normal equations: "
                                                     "solve with the matrix on the left."),
            (-expected, "The sign is flipped: the critic fits +grad_a Q."),
            (lambda: np.linalg.solve(np.einsum("smk,sml->kl", jac, jac), np.einsum("s,smk,sm->k", d, jac, dqda)),
             "Only the right-hand side is weighted by d: the matrix of the normal equations carries the same weights."),
            (lambda: np.linalg.solve(np.einsum("s,smk,sml->kl", d, jac, jac), np.einsum("smk,sm->k", jac, dqda)),
             "Only the matrix is weighted by d: the right-hand side of the normal equations carries the same weights."),
        ], 1e-8, pointer="Set the derivative of the weighted squared error in w to zero (Hint 1). ")
        worst = max(worst, compare(label, f"compatible weights w on a {n}-state MDP", yours, expected, 1e-8, hint,
                                   describe=lambda i: f"component {i[0]} of w"))
    passed(label, worst)


def offpolicy_dpg(student_fn, mdp=None, seed: int = 10) -> None:
    """Exercise 3.3: ``student_fn(features, scale, theta, d_beta, dqda)`` is the off-policy DPG of a tanh-linear policy, ``(k, m)``."""
    label = "3.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        n, m = problem.n_states, problem.action_dim
        k, scale = int(rng.integers(2, 4)), float(rng.uniform(1.0, 3.0))
        features = rng.normal(size=(n, k))
        theta = 0.5 * rng.normal(size=(k, m))
        policy = tabular.tanh_linear_policy(features, scale=scale)
        ev = tabular.exact_evaluation(problem, policy(jnp.asarray(theta)))
        d_beta = rng.dirichlet(np.ones(n))
        dqda = np.asarray(ev.dqda)
        # reference: a vector-Jacobian product through the library's policy (not the hand-derived chain rule)
        _, pullback = jax.vjp(policy, jnp.asarray(theta))
        expected = np.asarray(pullback(jnp.asarray(d_beta[:, None] * dqda))[0])
        t = np.tanh(features @ theta)
        weighted = d_beta[:, None] * dqda
        yours = call_on_copies(label, student_fn, features, scale, theta, d_beta, dqda,
                               names=["features", "scale", "theta", "d_beta", "dqda"])
        hint = diagnose(yours, expected, [
            (features.T @ (scale * weighted), "The derivative of tanh is missing: the chain rule passes through it."),
            (features.T @ (scale * (1 - t) * weighted), "The derivative of tanh is 1 - tanh^2, not 1 - tanh."),
            (features.T @ ((1 - t**2) * weighted), "The action scale is missing from the chain rule."),
            (features.T @ (scale * (1 - t**2) * dqda), "You left out the behaviour's state weights d_beta."),
            (-expected, "The sign is flipped: the gradient ascends J_beta."),
            (expected / n, "You averaged over the states: d_beta already weights them, so sum."),
            (features.T @ (scale * t * weighted), "The derivative of tanh is 1 - tanh^2, not tanh."),
            (features.T @ (scale**2 * (1 - t**2) * weighted), "The action scale enters once: you multiplied by it twice."),
            (features.T @ (scale * (1 - np.tanh(scale * features @ theta) ** 2) * weighted), "tanh's argument is "
             "features @ theta: the scale multiplies tanh's output, not its input."),
        ], 1e-9, pointer="Write mu_theta(s)_i in terms of theta's column i and apply the chain rule (Hints 1 and 2). ")
        worst = max(worst, compare(label, f"off-policy DPG, {n} states, {k} features", yours, expected, 1e-9, hint,
                                   describe=lambda i: f"feature {i[0]}, action component {i[1]}"))
    passed(label, worst)
