"""Probes: the part of a check that must run where the student's function is, because it traces that function.

A check that differentiates the student's function (``jax.grad`` over it) cannot do so across the grader's
verdict channel (:mod:`dpgcore.checks._replay`): the function lives in the kernel, the check in the server. Each
such step is a probe here, a small function ``probe(student_fn, *inputs)`` holding no reference, only the trace.
The check calls it through :func:`run`: in the student's notebook that calls the probe with the student's
function; in the verdict server it asks the kernel to run the probe by name, and the kernel runs only a probe
of :data:`PROBES` (never another module's function, never an attribute path a message names) and sends back
what it returned as plain data.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

__all__ = ["PROBES", "run", "actor_loss_gradient", "search_target_gradient", "mimic_loss_gradient",
           "reparameterized_gradient"]


def run(student_fn: Callable, probe: Callable, *args, **kwargs):
    """``probe(student_fn, *args, **kwargs)`` where ``student_fn`` runs: here, or in the kernel when ``student_fn``
    is the verdict server's proxy of the student's function."""
    if getattr(student_fn, "__dpg_proxy__", False):
        return student_fn.__dpg_probe__(probe.__name__, *args, **kwargs)
    return probe(student_fn, *args, **kwargs)


def actor_loss_gradient(student_fn, actor, critic, obs, action_scale, action_offset):
    """Exercise 6.2: the gradient in the actor's parameters of ``student_fn(actor, critic, obs, scale, offset)``."""
    return jax.grad(lambda p: student_fn(p, critic, obs, action_scale, action_offset))(actor)


def search_target_gradient(student_fn, actor_fn, actor, critic_fn, obs, eta, project):
    """Exercise 9.1: the gradient in the actor's parameters of the sum of the student's search target
    (``actor_fn(params, obs)``: the actor; the student's function sees ``obs -> actor_fn(params, obs)``)."""
    target = lambda p: jnp.sum(jnp.asarray(student_fn(lambda o: actor_fn(p, o), critic_fn, obs, eta, project)))  # noqa: E731
    return jax.grad(target)(actor)


def mimic_loss_gradient(student_fn, actor_fn, actor, obs, targets):
    """Exercise 9.2: the gradient in the actor's parameters of the student's mimic loss
    (``actor_fn(params, obs)``: the actor; the student's function sees ``obs -> actor_fn(params, obs)``)."""
    return jax.grad(lambda p: jnp.asarray(student_fn(lambda o: actor_fn(p, o), obs, targets)))(actor)


def reparameterized_gradient(student_fn, mean, log_var, eps):
    """Exercise 13.2: the gradients in ``mean`` and ``log_var`` of the sum of the student's sample at fixed ``eps``."""
    return jax.grad(lambda m, lv: jnp.sum(student_fn(m, lv, eps)), argnums=(0, 1))(jnp.asarray(mean), jnp.asarray(log_var))


PROBES = {probe.__name__: probe for probe in
          (actor_loss_gradient, search_target_gradient, mimic_loss_gradient, reparameterized_gradient)}
