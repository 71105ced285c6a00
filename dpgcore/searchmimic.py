r"""DDPG read as "search, then mimic".

Search: in every state of the batch, take a gradient step in *action* space,
:math:`\bar a_s = \mu_{\bar\theta}(s) + \eta \nabla_a Q(s, a)|_{a = \mu_{\bar\theta}(s)}`,
and hold it fixed. Mimic: regress the actor onto those targets,
:math:`L(\theta) = \frac{1}{|B|}\sum_s |\mu_\theta(s) - \bar a_s|^2`. At
:math:`\theta = \bar\theta` the two stories give parallel updates:

.. math::  \nabla_\theta L(\bar\theta) = \frac{2}{|B|}\sum_s \nabla_\theta\mu(s)^\top(\mu(s) - \bar a_s)
           = -2\eta\,\frac{1}{|B|}\sum_s \nabla_\theta\mu(s)^\top \nabla_a Q(s, \mu(s)),

minus :math:`2\eta` times the DDPG gradient. Only the first regression step
is DDPG: after it :math:`\mu_\theta \ne \mu_{\bar\theta}` and further steps
follow another direction. With a constraint set, the target is projected,
:math:`\bar a = \Pi(\Pi(\hat\mu) + \eta\nabla_a Q)`, and the loss is on the raw
output :math:`\hat\mu`, so no gradient passes through the projection.

On a finite MDP the search is exact (:func:`tabular_search`), and the
greedy search (the argmax of :math:`Q^\mu(s, \cdot)` in each state) repeated
is policy iteration (:func:`policy_iteration`).

The network functions are passed in (``actor_fn(params, obs) -> (B, m)``
raw outputs, ``critic_fn(params, obs, actions) -> (B,)``), so this module
works with any networks, in float64 for the theory or float32 in ``rl``.

References:
  Lin, Hung, Yang, Hsieh, Liu (2021). Escaping from Zero Gradient:
  Revisiting Action-Constrained Reinforcement Learning via Frank-Wolfe Policy
  Optimization. UAI. arXiv:2102.11055.
  Silver et al. (2014). Deterministic Policy Gradient Algorithms. ICML.
  rlax's ``dpg_loss(a_t, dqda_t)`` (rlax/_src/policy_gradients.py) is this mimic loss for one state, per
  action component: it returns the vector 0.5 (stop_gradient(a_t + dqda_t) - a_t)^2 of length m (eta = 1 and a
  factor 1/2), which the caller sums over the components and averages over the batch.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import jax.scipy.optimize  # noqa: F401  (BFGS for the greedy search)
import numpy as np

from dpgcore import (
    _float64,  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
    _validate,
    tabular,
)

Array = jax.Array

__all__ = [
    "search_targets",
    "mimic_loss",
    "ddpg_loss",
    "mimic_regression",
    "regression_displacement",
    "regression_cosines",
    "tree_cosine",
    "tabular_search",
    "greedy_search",
    "policy_iteration",
]


# ---------------------------------------------------------------- the doors
# Each public function checks what it is given once, where it is concrete; under jit or jax.grad (the rl update
# calls search_targets and mimic_loss there) a traced argument passes, its values unknown.


def _check_eta(eta) -> float:
    return _validate.real(eta, "eta", low=0.0, low_open=True, what="search step size")


def _traced(*trees) -> bool:
    return any(_validate._is_tracer(leaf) for tree in trees for leaf in jax.tree_util.tree_leaves(tree))


def _check_tree(tree, name: str, what: str = "parameters", empty: bool = False):
    """A pytree of finite real arrays (network parameters, a displacement), at least one unless ``empty``."""
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves and not empty:
        raise ValueError(f"{name} must be a pytree of arrays ({what}), got {_validate.show(tree)} with no array in it")
    for leaf in leaves:
        if _validate._is_tracer(leaf):
            continue
        if not (_validate._is_array(leaf) and getattr(leaf.dtype, "kind", "") in "iuf"):
            raise ValueError(f"{name} must be a pytree of real arrays ({what}), got a leaf {_validate.show(leaf)}")
        if not np.all(np.isfinite(np.asarray(leaf))):
            raise ValueError(f"{name} must be finite; a leaf of shape {tuple(leaf.shape)} holds NaN or inf")
    return tree


def _check_networks(actor_params, obs, actor_fn, critic_params=None, critic_fn=None, project=None, with_critic=True):
    _check_tree(actor_params, "actor_params", "the actor's parameters")
    _validate.array(obs, "obs", what="a batch of observations, as actor_fn takes them")
    _validate.callable_(actor_fn, "actor_fn", "actor_fn(params, obs) -> (B, m)")
    if with_critic:
        # a critic without parameters (a fixed Q) is passed None
        _check_tree(critic_params, "critic_params", "the critic's parameters", empty=True)
        _validate.callable_(critic_fn, "critic_fn", "critic_fn(params, obs, actions) -> (B,)")
    if project is not None:
        _validate.callable_(project, "project", "a map (B, m) -> (B, m), or None")


@contextlib.contextmanager
def _networks(concrete: bool, names: str):
    """Around a call of the caller's networks: on concrete arguments, their failure is one line naming ours."""
    try:
        yield
    except (TypeError, ValueError) as err:
        if not concrete:
            raise
        text = " ".join(str(err).split())[:200] or type(err).__name__
        raise ValueError(f"the networks failed on these {names} ({type(err).__name__}: {text}); check the shape of obs "
                         "against actor_fn and critic_fn") from None


def _finite_out(out, concrete: bool, what: str, names: str):
    """``out``, unless concrete and holding a NaN or inf: the networks overflowed float64 at these inputs."""
    if concrete and not all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(out)):
        raise ValueError(f"{what} is not finite: the networks overflow float64 at these {names}; rescale them")
    return out


def _check_regression(actor_params, obs, learning_rate, n_steps) -> tuple[float, int]:
    """The regression's step and number of steps, priced by the size of one gradient step."""
    lr = _validate.real(learning_rate, "learning_rate", low=0.0, low_open=True, what="step size")
    n_steps = _validate.count(n_steps, "n_steps", what="regression steps")
    size = sum(int(np.size(leaf)) for leaf in jax.tree_util.tree_leaves(actor_params)) * max(1, int(np.shape(obs)[0]))
    _validate.work(n_steps * (1e-5 + 2e-8 * size), "n_steps", n_steps, "the regression steps")
    return lr, n_steps


def _actions(actor_fn, actor_params, obs, project):
    raw = actor_fn(actor_params, obs)
    return raw, (raw if project is None else project(raw))


def search_targets(actor_params, critic_params, obs, eta, actor_fn: Callable, critic_fn: Callable, project: Callable | None = None) -> Array:
    r"""The search step, held fixed: :math:`\bar a = \mu(s) + \eta \nabla_a Q(s, \mu(s))`, ``(B, m)``.

    With ``project`` (a map ``(B, m) -> (B, m)``, for example
    :func:`dpgcore.constraints.project_reacher`), :math:`\mu = \Pi(\hat\mu)`
    and the target is :math:`\Pi(\mu + \eta\nabla_a Q(s, \mu))`, feasible.

    The result is wrapped in ``stop_gradient``: the target is data for the regression.
    """
    eta = _check_eta(eta)
    concrete = not _traced(actor_params, critic_params, obs, eta)
    if concrete:
        _check_networks(actor_params, obs, actor_fn, critic_params, critic_fn, project)
    with _networks(concrete, "actor_params, critic_params and obs"):
        _, act = _actions(actor_fn, actor_params, obs, project)
        dqda = jax.grad(lambda a: jnp.sum(critic_fn(critic_params, obs, a)))(act)
        target = act + eta * dqda
        if project is not None:
            target = project(target)
    return _finite_out(jax.lax.stop_gradient(target), concrete, "the search target", "actor_params, critic_params and obs")


def mimic_loss(actor_params, obs, targets, actor_fn: Callable) -> Array:
    r""":math:`L(\theta) = \frac{1}{|B|}\sum_s |\hat\mu_\theta(s) - \bar a_s|^2` on the raw output; a scalar.

    Sum over action dimensions, mean over the batch (so its gradient at
    :math:`\bar\theta` is exactly :math:`-2\eta` times the DDPG gradient).
    """
    concrete = not _traced(actor_params, obs, targets)
    if concrete:
        _check_networks(actor_params, obs, actor_fn, with_critic=False)
        _validate.array(targets, "targets", ndim=2, shape_text="(B, m)", what="the search targets")
    with _networks(concrete, "actor_params and obs"):
        raw = actor_fn(actor_params, obs)
    if concrete and np.shape(raw) != np.shape(targets):
        raise ValueError(f"targets must have the shape of the actor's outputs, {tuple(np.shape(raw))}, got {np.shape(targets)}")
    loss = jnp.mean(jnp.sum((raw - targets) ** 2, axis=-1))
    return _finite_out(loss, concrete, "the mimic loss", "actor_params, obs and targets")


def ddpg_loss(actor_params, critic_params, obs, actor_fn: Callable, critic_fn: Callable, project: Callable | None = None) -> Array:
    r"""DDPG's actor loss :math:`-\frac{1}{|B|}\sum_s Q(s, \mu_\theta(s))` (through ``project`` if given)."""
    concrete = not _traced(actor_params, critic_params, obs)
    if concrete:
        _check_networks(actor_params, obs, actor_fn, critic_params, critic_fn, project)
    with _networks(concrete, "actor_params, critic_params and obs"):
        _, act = _actions(actor_fn, actor_params, obs, project)
        loss = -jnp.mean(critic_fn(critic_params, obs, act))
    return _finite_out(loss, concrete, "the DDPG loss", "actor_params, critic_params and obs")


def mimic_regression(actor_params, critic_params, obs, eta, learning_rate: float, n_steps: int, actor_fn: Callable,
                     critic_fn: Callable, project: Callable | None = None):
    r"""One search, then ``n_steps`` plain gradient steps on the mimic loss with the targets held fixed.

    Returns:
      the actor parameters after the regression. With ``n_steps = 1`` the
      displacement is :math:`2\eta\alpha` times the DDPG ascent direction; with
      more steps it turns away from it (measure it with :func:`tree_cosine`).
    """
    eta = _check_eta(eta)
    _check_networks(actor_params, obs, actor_fn, critic_params, critic_fn, project)
    learning_rate, n_steps = _check_regression(actor_params, obs, learning_rate, n_steps)
    targets = search_targets(actor_params, critic_params, obs, eta, actor_fn, critic_fn, project)
    grad = jax.grad(mimic_loss)

    def step(params, _):
        g = grad(params, obs, targets, actor_fn)
        return jax.tree_util.tree_map(lambda p, d: p - learning_rate * d, params, g), None

    with _networks(True, "actor_params, critic_params and obs"):
        params, _ = jax.lax.scan(step, actor_params, None, length=n_steps)
    return _finite_out(params, True, "the regressed parameters", "actor_params, critic_params, obs and learning_rate")


def regression_displacement(jacobians, dqda, eta, learning_rate, n_steps) -> Array:
    r"""The displacement :math:`\theta_k - \bar\theta` after ``n_steps`` plain gradient steps on the mimic loss, in closed form.

    For a policy linear in its parameters around :math:`\bar\theta`,
    :math:`\mu_\theta(s) = \mu_{\bar\theta}(s) + J_s(\theta - \bar\theta)` (exact for a linear policy, the
    first-order picture for a network), the mimic loss of the targets :math:`\bar a_s = \mu_{\bar\theta}(s) + \eta g_s`
    is least squares in :math:`\delta = \theta - \bar\theta`: :math:`L(\delta) = \frac{1}{B}\sum_s |J_s\delta - \eta g_s|^2`.
    Gradient descent from :math:`\delta_0 = 0` with rate :math:`\alpha` is the affine map
    :math:`\delta_{j+1} = (I - \alpha H)\delta_j + \alpha c`, :math:`H = \frac{2}{B}\sum_s J_s^\top J_s`,
    :math:`c = \frac{2\eta}{B}\sum_s J_s^\top g_s`, whose :math:`k`-th iterate sums a geometric series along each
    eigenvector of :math:`H`:

    .. math::  \delta_k = \sum_{\lambda_i > 0} \frac{1 - (1 - \alpha\lambda_i)^k}{\lambda_i}\, v_i v_i^\top c .

    (:math:`c` lies in the range of :math:`H`, so the null space contributes nothing.) ``k = 1`` is
    :math:`2\eta\alpha` times DDPG's batch direction; ``k -> infinity`` (with :math:`0 < \alpha\lambda_i < 2`) is
    :math:`\eta (J^\top J)^+ J^\top g`, the minimum-norm least-squares step (notebook 09, Exercise 9.3).

    Args:
      jacobians: ``(B, m, p)``, :math:`J_s = \partial\mu_\theta(s)/\partial\theta` at :math:`\bar\theta`.
      dqda: ``(B, m)``, the action gradients :math:`g_s` of the search.
      eta: the search step, > 0.
      learning_rate: the regression's step :math:`\alpha`, > 0.
      n_steps: ``k``, a non-negative integer (any size: nothing is iterated).

    Returns:
      ``(p,)``, float64.

    Raises:
      ValueError: on shapes that do not match, a non-positive ``eta`` or ``learning_rate``, or a bad ``n_steps``.
    """
    eta = _check_eta(eta)
    J = _validate.array(jacobians, "jacobians", what="the policy's Jacobians (B, m, p)")
    g = _validate.array(dqda, "dqda", what="the action gradients (B, m)")
    if J.ndim != 3 or g.shape != J.shape[:2]:
        raise ValueError(f"jacobians must be (B, m, p) and dqda (B, m) with the same B and m, got {J.shape} and {g.shape}")
    if J.size == 0:
        raise ValueError(f"jacobians must hold at least one state, action and parameter, got shape {J.shape}")
    lr = _validate.real(learning_rate, "learning_rate", low=0.0, low_open=True, what="step size")
    if isinstance(n_steps, float):
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    n_steps = _validate.integer(n_steps, "n_steps", 0)
    B = J.shape[0]
    # H = (2/B) J^T J = V diag(2 s^2 / B) V^T from the thin SVD of the stacked Jacobian: no null space to divide by
    _, s, vt = np.linalg.svd(J.reshape(-1, J.shape[2]), full_matrices=False)
    keep = s > max(J.shape[0] * J.shape[1], J.shape[2]) * np.finfo(np.float64).eps * (s[0] if s.size else 0.0)
    s, vt = s[keep], vt[keep]
    lam = 2.0 * s**2 / B
    c = vt @ ((2.0 * eta / B) * np.einsum("bmp,bm->p", J, g))
    x = lr * lam
    k = int(n_steps)
    with np.errstate(over="ignore", invalid="ignore"):
        # (1 - (1 - x)^k) / lam: below x = 1/2 through log1p/expm1 (no cancellation at small x, any k), above by the power
        stable = -np.expm1(k * np.log1p(-np.minimum(x, 0.5))) / lam
        direct = (1.0 - np.power(1.0 - x, k)) / lam
    series = np.where(x < 0.5, stable, direct)
    out = vt.T @ (series * c)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"the displacement overflows float64 at these jacobians and dqda (entries up to "
                         f"{float(np.max(np.abs(J))):.3g} and {float(np.max(np.abs(g))):.3g}); rescale them")
    return jnp.asarray(out)


def regression_cosines(actor_params, critic_params, obs, eta, learning_rate, n_steps: int, actor_fn: Callable,
                       critic_fn: Callable) -> Array:
    r"""Cosine between the displacement after k regression steps and DDPG's ascent direction, ``k = 1..n_steps``.

    One search at ``actor_params``, then ``n_steps`` plain gradient steps on the mimic loss (one compiled scan).

    Returns:
      ``(n_steps,)``: entry ``k - 1`` is :math:`\cos(\theta_k - \bar\theta,\ -\nabla_\theta L_{\mathrm{DDPG}})`; 1 at ``k = 1``.
    """
    eta = _check_eta(eta)
    _check_networks(actor_params, obs, actor_fn, critic_params, critic_fn)
    learning_rate, n_steps = _check_regression(actor_params, obs, learning_rate, n_steps)
    with _networks(True, "actor_params, critic_params and obs"):
        out = _regression_cosines(actor_params, critic_params, obs, eta, learning_rate, n_steps, actor_fn, critic_fn)
    return _finite_out(out, True, "the cosines", "actor_params, critic_params, obs and learning_rate")


@functools.partial(jax.jit, static_argnums=(5, 6, 7))
def _regression_cosines(actor_params, critic_params, obs, eta, learning_rate, n_steps, actor_fn, critic_fn):
    targets = search_targets(actor_params, critic_params, obs, eta, actor_fn, critic_fn)
    ascent = jax.tree_util.tree_map(jnp.negative, jax.grad(ddpg_loss)(actor_params, critic_params, obs, actor_fn, critic_fn))

    def step(params, _):
        g = jax.grad(mimic_loss)(params, obs, targets, actor_fn)
        params = jax.tree_util.tree_map(lambda p, d: p - learning_rate * d, params, g)
        moved = jax.tree_util.tree_map(lambda p, p0: p - p0, params, actor_params)
        return params, tree_cosine(moved, ascent)

    return jax.lax.scan(step, actor_params, None, length=n_steps)[1]


def tree_cosine(a, b) -> Array:
    r"""Cosine of the angle between two parameter pytrees, flattened: :math:`\langle a, b\rangle / (|a||b|)`.

    Raises:
      ValueError: ``a`` or ``b`` not a pytree of finite real arrays, trees of different structure or leaf shapes, or
      a tree of norm 0 (no direction: the cosine is undefined).
    """
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    if not _traced(a, b):
        _check_tree(a, "a", "a parameter pytree")
        _check_tree(b, "b", "a parameter pytree")
        ta, tb = jax.tree_util.tree_structure(a), jax.tree_util.tree_structure(b)
        if ta != tb:
            raise ValueError(f"a and b must be pytrees of the same structure, got {ta} and {tb}")
        for i, (x, y) in enumerate(zip(la, lb)):
            if np.shape(x) != np.shape(y):
                raise ValueError(f"a and b must have leaves of the same shapes, got {np.shape(x)} and {np.shape(y)} at leaf {i}")
        for name, leaves in (("a", la), ("b", lb)):
            if not any(np.any(np.asarray(x) != 0) for x in leaves):
                raise ValueError(f"{name} is zero everywhere: it has no direction, so its cosine with the other is undefined")
    # each tree divided by its largest entry first: the cosine does not change, and no square overflows
    sa, sb = (jnp.max(jnp.stack([jnp.max(jnp.abs(x)) for x in leaves])) for leaves in (la, lb))
    la, lb = [x / sa for x in la], [y / sb for y in lb]
    dot = sum(jnp.vdot(x, y) for x, y in zip(la, lb))
    na = jnp.sqrt(sum(jnp.vdot(x, x) for x in la))
    nb = jnp.sqrt(sum(jnp.vdot(y, y) for y in lb))
    return dot / (na * nb)


# ---------------------------------------------------------------- the tabular view


def tabular_search(mdp: tabular.FiniteMDP, actions, eta) -> Array:
    r"""Exact search on a finite MDP: :math:`\bar a_s = a_s + \eta \nabla_a Q^\mu(s, a)|_{a = a_s}`, ``(n, m)``.

    For small :math:`\eta` the searched policy is better in every state
    (policy improvement: :math:`Q^\mu(s, \bar a_s) > V^\mu(s)` wherever the gradient is non-zero).
    """
    eta = _check_eta(eta)
    _check_mdp(mdp)
    dqda = tabular.action_value_gradient(mdp, actions)  # validates actions
    return jnp.asarray(actions, jnp.float64) + eta * dqda


def greedy_search(mdp: tabular.FiniteMDP, actions, n_starts: int = 8, seed: int = 0, start_scale: float = 2.0) -> Array:
    r"""The greedy search :math:`\bar a_s = \arg\max_a Q^\mu(s, a)`, ``V^\mu`` held fixed; ``(n, m)``.

    :math:`Q^\mu(s, \cdot)` is not concave (the softmax transitions), so each
    state runs BFGS from ``n_starts`` points: the current action and
    ``n_starts - 1`` normal draws of scale ``start_scale`` (from ``seed``),
    and keeps the best. Never worse than the current action.

    Raises:
      ValueError: bad ``actions``, ``n_starts < 1``, a bad ``seed``, ``start_scale < 0``, or a search priced above the
      work budget (``n_states * n_starts`` BFGS runs).
    """
    _check_mdp(mdp)
    n_starts, seed, start_scale = _check_starts(mdp, n_starts, seed, start_scale, 1)
    V = tabular.value(mdp, actions)  # validates actions
    rng = np.random.default_rng(seed)
    starts = np.concatenate(
        [np.asarray(actions, np.float64)[:, None], start_scale * rng.normal(size=(mdp.n_states, n_starts - 1, mdp.action_dim))], 1
    )
    return _greedy(mdp, jnp.asarray(starts), jnp.asarray(V))


def _check_mdp(mdp) -> None:
    _validate.instance(mdp, "mdp", tabular.FiniteMDP, "from tabular.random_mdp or tabular.FiniteMDP")


# one BFGS run with its Newton polish, per state and start, once compiled (the compilation itself: a few seconds)
_SECONDS_PER_SEARCH = 2e-3
_COMPILE_SECONDS = 5.0


def _check_starts(mdp, n_starts, seed, start_scale, n_searches: int):
    n_starts = _validate.count(n_starts, "n_starts", what="BFGS starts per state")
    seed = _validate.seed(seed)
    start_scale = _validate.real(start_scale, "start_scale", low=0.0, what="scale of the random starts")
    _validate.fits(float(mdp.n_states) * n_starts * mdp.action_dim, "n_starts", n_starts, "the starting points")
    name, value = ("n_starts", n_starts) if n_searches == 1 else ("n_iterations * n_starts", f"{n_searches} * {n_starts}")
    _validate.work(_COMPILE_SECONDS + n_searches * mdp.n_states * n_starts * _SECONDS_PER_SEARCH, name, value,
                   f"{n_searches} greedy search{'es' if n_searches > 1 else ''} of {mdp.n_states} states",
                   "use fewer starts or iterations")
    return n_starts, seed, start_scale


@functools.partial(jax.jit, static_argnums=0)
def _greedy(mdp, starts, V):
    def q(s, a):
        return mdp.reward(s, a) + mdp.gamma * mdp.transition(s, a) @ V

    def best_from(s, a0):
        res = jax.scipy.optimize.minimize(lambda a: -q(s, a), a0, method="BFGS", tol=1e-13)
        x = res.x
        for _ in range(3):  # Newton polish where Q is locally concave: BFGS stalls near 1e-8 in the gradient
            g, H = jax.grad(q, 1)(s, x), jax.hessian(q, 1)(s, x)
            step = jnp.linalg.solve(H, g)
            concave = jnp.all(jnp.linalg.eigvalsh(H) < 0)
            x = jnp.where(concave & jnp.all(jnp.isfinite(step)), x - step, x)
        return x, q(s, x)

    def per_state(s, starts_s):
        xs, vals = jax.vmap(lambda a0: best_from(s, a0))(starts_s)
        vals = jnp.where(jnp.isfinite(vals), vals, -jnp.inf)
        vals = vals.at[0].set(jnp.maximum(vals[0], q(s, starts_s[0])))  # never worse than the current action
        xs = xs.at[0].set(jnp.where(q(s, xs[0]) >= q(s, starts_s[0]), xs[0], starts_s[0]))
        return xs[jnp.argmax(vals)]

    return jax.vmap(per_state)(jnp.arange(mdp.n_states), starts)


def policy_iteration(mdp: tabular.FiniteMDP, actions0, n_iterations: int = 20, n_starts: int = 8, seed: int = 0):
    r"""Repeated greedy search: :math:`\mu_{k+1}(s) = \arg\max_a Q^{\mu_k}(s, a)`.

    Returns:
      ``(actions, objectives)``: the final policy and :math:`J(\mu_k)` for
      ``k = 0..n_iterations``, ``(n_iterations + 1,)`` (non-decreasing: policy improvement).
    """
    _check_mdp(mdp)
    actions = _validate.array(actions0, "actions0", shape=(mdp.n_states, mdp.action_dim),
                              shape_text="(n_states, action_dim)", what="the starting policy")
    n_iterations = _validate.count(n_iterations, "n_iterations", what="greedy improvements")
    n_starts, seed, _ = _check_starts(mdp, n_starts, seed, 2.0, n_iterations)
    _validate.seed(seed + n_iterations, "seed + n_iterations")  # each iteration draws its starts from seed + k
    actions = jnp.asarray(actions)
    try:
        objectives = [float(tabular.objective(mdp, actions))]
    except ValueError as err:
        raise ValueError(f"actions0: {err}") from None
    for k in range(n_iterations):
        actions = greedy_search(mdp, actions, n_starts=n_starts, seed=seed + k)
        objectives.append(float(tabular.objective(mdp, actions)))
    return actions, np.asarray(objectives)
