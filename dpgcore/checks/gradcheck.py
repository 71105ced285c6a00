"""Checks for notebook 00, over :mod:`dpgcore.gradcheck`: finite differences and hand-derived gradients.

Every check computes its reference first, calls the student's function on
copies of fresh random inputs, and names the typical mistake it recognises;
no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed

__all__ = ["central_difference", "quadratic_form_gradient", "softmax_transition_jacobian"]


def _test_functions():
    # smooth, non-polynomial, with gradients of order one
    yield lambda x: jnp.sum(jnp.sin(x) * x**2), "sum(sin(x) x^2)"
    yield lambda x: jnp.log(1.0 + jnp.sum(x**2)) + jnp.prod(jnp.cos(x)), "log(1 + |x|^2) + prod(cos x)"


def _differences(f, x, h):
    """Forward, backward and central differences of ``f`` at ``x`` with step ``h``, each shaped like ``x``."""
    fx = float(f(x))
    forward, backward, central = (np.zeros_like(x) for _ in range(3))
    for i in np.ndindex(x.shape):
        step = np.zeros_like(x)
        step[i] = h
        up, down = float(f(x + step)), float(f(x - step))
        forward[i], backward[i], central[i] = (up - fx) / h, (fx - down) / h, (up - down) / (2 * h)
    return forward, backward, central


@exercise_check
def central_difference(student_fn, seed: int = 0) -> None:
    """Exercise 0.1: ``student_fn(f, x, h)`` is the central-difference gradient of scalar ``f`` at ``x`` with step ``h``."""
    label = "0.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    # steps large enough that a different step, a one-sided difference or the exact derivative is visibly off
    for shape, h in [((3,), 1e-2), ((2, 3), 1e-3)]:
        for f, name in _test_functions():
            x = rng.normal(size=shape)
            forward, backward, expected = _differences(f, x, h)
            exact = np.asarray(jax.grad(f)(jnp.asarray(x)))
            fixed_steps = [_differences(f, x, fixed)[2] for fixed in (1e-5, 1e-6, 1e-4)]
            yours = call_on_copies("0.1", student_fn, f, x, h, names=["f", "x", "h"])
            hint = diagnose(yours, expected, [
                (forward, "This is the forward difference, one-sided: its error is O(h). Step both ways (Hint 1)."),
                (backward, "This is the backward difference, one-sided: its error is O(h). Step both ways (Hint 1)."),
                (expected / 2, "Yours is half the central difference: count how far apart the two points are."),
                (expected * h, "You did not divide by the step: a difference quotient divides by the distance between "
                               "the two points."),
                (2 * h * expected, "You did not divide at all: a difference quotient divides by the distance between "
                                   "the two points."),
                (2 * expected, "Yours is twice the central difference: count how far apart the two points are."),
                *[(c, "You did not use the step h passed in (a fixed step of your own, or the exact derivative): "
                      "the check passes different h.") for c in fixed_steps + [exact]],
                (expected.reshape(-1), "Return an array shaped like x (reshape your result to x.shape)."),
                (expected.T, "Return an array shaped like x, not its transpose."),
                (lambda: -expected, "The sign is flipped: subtract the value below x from the value above it."),
                (lambda: _differences(f, x, h / 2)[2], "You stepped h / 2 each way: step h each way and divide by 2h."),
            ], 1e-8, pointer="Perturb one coordinate at a time and use the h passed in.")
            # central differences reproduced with the same h: only rounding, ~1e-12 at h = 1e-3
            worst = max(worst, compare(label, f"central difference of {name}, x of shape {shape}, h = {h:g}", yours,
                                       expected, 1e-8, hint))
    passed(label, worst)


@exercise_check
def quadratic_form_gradient(student_fn, seed: int = 0) -> None:
    """Exercise 0.2: ``student_fn(A, b, x)`` is the gradient of ``x^T A x + b^T x`` (A not symmetric)."""
    label = "0.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for n in [2, 4, 5]:
        A, b, x = rng.normal(size=(n, n)), rng.normal(size=n), rng.normal(size=n)
        expected = np.asarray(jax.grad(lambda v: v @ A @ v + b @ v)(jnp.asarray(x)))
        yours = call_on_copies(label, student_fn, A, b, x, names=["A", "b", "x"])
        hint = diagnose(yours, expected, [
            (2 * A @ x + b, "You treated A as symmetric: here it is not, and the two places where x appears "
                            "in the quadratic term contribute different vectors."),
            (2 * A.T @ x + b, "You treated A as symmetric: here it is not, and the two places where x appears "
                              "in the quadratic term contribute different vectors."),
            (A @ x + b, "You differentiated only one of the two places where x appears in x^T A x."),
            (A.T @ x + b, "You differentiated only one of the two places where x appears in x^T A x."),
            (expected - b, "You dropped the gradient of the linear term b^T x."),
            (-expected, "The sign is flipped."),
            ((A + A.T) @ x - b, "The linear term's gradient is +b: you subtracted it."),
            (2 * (A + A.T) @ x + b, "You counted the quadratic term twice: the two places where x appears give A x and "
                                    "A^T x, once each."),
            (A @ x + A.T @ x + 2 * b, "The gradient of b^T x is b, once."),
            (lambda: (A + A.T) @ x + b * x, "The gradient of b^T x is b itself, it does not depend on x."),
        ], 1e-9, pointer="Write the quadratic term as a double sum and differentiate in x_k (Hint 1). ")
        # closed form against autodiff: only float64 rounding, ~1e-15
        worst = max(worst, compare(label, f"gradient of x^T A x + b^T x, n = {n}", yours, expected, 1e-9, hint,
                                   describe=lambda i: f"component {i[0]}"))
    passed(label, worst)


def _softmax(z):
    e = np.exp(z - z.max())
    return e / e.sum()


@exercise_check
def softmax_transition_jacobian(student_fn, seed: int = 0) -> None:
    r"""Exercise 0.3: ``student_fn(W, c, a)`` is :math:`\partial p / \partial a`, ``(n, m)``, for ``p = softmax(W a + c)``."""
    label = "0.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    # the last case shifts every logit by 800 (softmax does not change): exp overflows unless the largest
    # logit is subtracted first
    for n, m, offset in [(3, 1, 0.0), (4, 2, 0.0), (6, 3, 0.0), (5, 2, 800.0)]:
        W, c, a = rng.normal(size=(n, m)), offset + rng.normal(size=n), rng.normal(size=m)
        expected = np.asarray(jax.jacobian(lambda act: jax.nn.softmax(jnp.asarray(W) @ act + c))(jnp.asarray(a)))
        p = _softmax(W @ a + c)
        dp_dz = np.diag(p) - np.outer(p, p)
        yours = call_on_copies(label, student_fn, W, c, a, names=["W", "c", "a"])
        pointer = "Derive dp_j/dz_k in two cases and chain with dz/da (Hints 1 and 2)."
        sums = np.sum(yours, axis=0) if np.shape(yours) == (n, m) else np.zeros(1)
        if np.all(np.isfinite(sums)) and np.max(np.abs(sums)) > 1e-9:  # a property every answer has, not a mistake
            pointer += " Test in your head: the columns must sum to 0, since p sums to 1 for every a."
        hint = diagnose(yours, expected, [
            (np.diag(p) @ W, "You kept only the j = k case: every probability also depends on every other logit, "
                             "through the normaliser (the j != k case of Hint 1)."),
            (-expected, "The sign is flipped: raising logit j raises p_j."),
            (dp_dz, "Yours is n x n: that is the derivative in the logits z; the chain rule still needs dz/da."),
            (expected.T, "Yours is the transpose: rows are next states, columns are action components."),
            (-np.outer(p, p) @ W, "You kept only the j != k case: the j = k case has an extra term."),
            (lambda: (np.diag(_softmax(W @ a)) - np.outer(_softmax(W @ a), _softmax(W @ a))) @ W,
             "You left out c: the probabilities are the softmax of W a + c, so the Jacobian is taken there."),
            ((np.diag(p) + np.outer(p, p)) @ W, "The j != k case enters with a minus: raising logit k lowers every other "
                                                "p_j through the normaliser."),
            ((np.eye(n) - np.outer(p, np.ones(n))) @ W, "You differentiated log p instead of p: multiply by p_j (the "
                                                        "softmax's derivative is p_j (delta_jk - p_k))."),
            (lambda: (np.diag(p) - np.outer(p, p)) @ W * 2, "Off by a factor 2: p_j (delta_jk - p_k) has no 2."),
        ], 1e-9, pointer=pointer)
        if offset and not np.all(np.isfinite(yours)):  # an overflow, not a wrong formula: say so instead of the fallback
            hint = ("This case has logits near 800 and yours is not finite: exp overflowed. Subtract the largest logit "
                    "before exponentiating (softmax does not change).")
        elif offset:
            hint += (" This case has logits near 800: if exp overflowed, subtract the largest logit before "
                     "exponentiating (softmax does not change).")
        worst = max(worst, compare(label, f"d p / d a for n = {n} states, m = {m}" + (", logits near 800" if offset else ""),
                                   yours, expected, 1e-9, hint.strip(),
                                   describe=lambda i: f"next state {i[0]}, action component {i[1]}"))
    passed(label, worst)
