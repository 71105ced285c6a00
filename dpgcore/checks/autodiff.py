"""Checks for notebook 00: finite differences and hand-derived gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks._base import call, compare, passed

__all__ = ["central_difference", "quadratic_form_gradient", "softmax_transition_jacobian"]


def _test_functions():
    # smooth, non-polynomial, with gradients of order one: central differences resolve them to ~1e-10
    yield lambda x: jnp.sum(jnp.sin(x) * x**2), "sum(sin(x) x^2)"
    yield lambda x: jnp.log(1.0 + jnp.sum(x**2)) + jnp.prod(jnp.cos(x)), "log(1 + |x|^2) + prod(cos x)"


def central_difference(student_fn, seed: int = 0) -> None:
    """Exercise 0.1: ``student_fn(f, x, h)`` returns the central-difference gradient of scalar ``f`` at ``x``."""
    label = "0.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for shape in [(3,), (2, 3)]:
        for f, name in _test_functions():
            x = rng.normal(size=shape)
            yours = call(label, student_fn, f, x, 1e-5)
            expected = np.asarray(jax.grad(f)(jnp.asarray(x)))
            forward = np.array([(float(f(x + 1e-5 * e.reshape(shape))) - float(f(x))) / 1e-5 for e in np.eye(x.size)])
            hint = "Use (f(x + h e_i) - f(x - h e_i)) / (2h) for every coordinate i of x."
            if np.shape(yours) == forward.shape and np.allclose(np.asarray(yours, float).reshape(-1), forward, rtol=1e-9):
                hint = "This is the forward difference (error O(h)); use the central one, (f(x+h e_i) - f(x-h e_i)) / (2h)."
            elif np.shape(yours) == expected.shape and np.allclose(2 * np.asarray(yours, float), expected, rtol=1e-6):
                hint = "Yours is half the gradient: divide by 2h, not 4h (or by h with a step of 2h)."
            elif np.shape(yours) == expected.shape and np.allclose(np.asarray(yours, float), 2 * expected, rtol=1e-6):
                hint = "Yours is twice the gradient: divide by 2h, not h."
            # float64 central differences with h = 1e-5: truncation ~1e-10, round-off ~1e-11
            worst = max(worst, compare(label, f"gradient of {name}, x of shape {shape}", yours, expected, 1e-7, hint))
    passed(label, worst)


def quadratic_form_gradient(student_fn, seed: int = 0) -> None:
    """Exercise 0.2: ``student_fn(A, b, x)`` is the gradient of ``x^T A x + b^T x`` (A not symmetric)."""
    label = "0.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for n in [2, 4, 5]:
        A, b, x = rng.normal(size=(n, n)), rng.normal(size=n), rng.normal(size=n)
        yours = call(label, student_fn, A, b, x)
        expected = (A + A.T) @ x + b
        hint = ""
        if np.shape(yours) == (n,):
            y = np.asarray(yours, float)
            if np.allclose(y, 2 * A @ x + b):
                hint = "You used 2 A x, which holds only for symmetric A: the gradient of x^T A x is (A + A^T) x."
            elif np.allclose(y, (A + A.T) @ x):
                hint = "You dropped the linear term: add b."
            elif np.allclose(y, A @ x + b):
                hint = "x appears twice in x^T A x: differentiate both, giving (A + A^T) x."
        # closed form against closed form: only float64 rounding, ~1e-15
        worst = max(worst, compare(label, f"gradient of x^T A x + b^T x, n = {n}", yours, expected, 1e-9, hint,
                                   describe=lambda i: f"component {i[0]}"))
    passed(label, worst)


def softmax_transition_jacobian(student_fn, seed: int = 0) -> None:
    r"""Exercise 0.3: ``student_fn(W, c, a)`` is :math:`\partial p / \partial a`, ``(n, m)``, for ``p = softmax(W a + c)``."""
    label = "0.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for n, m in [(3, 1), (4, 2), (6, 3)]:
        W, c, a = rng.normal(size=(n, m)), rng.normal(size=n), rng.normal(size=m)
        yours = call(label, student_fn, W, c, a)
        p = np.asarray(jax.nn.softmax(W @ a + c))
        expected = np.asarray(jax.jacobian(lambda act: jax.nn.softmax(jnp.asarray(W) @ act + c))(jnp.asarray(a)))
        hint = "The softmax Jacobian is diag(p) - p p^T; chain it with d(logits)/da = W."
        if np.shape(yours) == (n, m):
            y = np.asarray(yours, float)
            if np.allclose(y, np.diag(p) @ W):
                hint = "You kept diag(p) W but dropped - p p^T W: every probability depends on every logit through the normaliser."
        elif np.shape(yours) == (n, n):
            hint = "Yours is n x n: that is d p / d logits; multiply by W = d logits / d a to get n x m."
        if np.shape(yours) == (n, m) and not np.allclose(np.sum(yours, axis=0), 0.0, atol=1e-9):
            hint += " Check: the columns of your Jacobian should sum to 0, since p sums to 1 for every a."
        worst = max(worst, compare(label, f"d p / d a for n = {n} states, m = {m}", yours, expected, 1e-9, hint.strip(),
                                   describe=lambda i: f"next state {i[0]}, action component {i[1]}"))
    passed(label, worst)
