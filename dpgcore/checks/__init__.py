"""Exercise checks: one function per exercise, in the style of Gymnasium's ``check_env``.

Each check calls the student's function on the notebook's problem and on fresh
random inputs, prints one line when it is right, and raises ``CheckFailed`` (an ``AssertionError``)
naming the exercise, the quantity, the worst element and the likeliest cause
when it is not. Every check is built the same way (:mod:`dpgcore.checks._base`):
it computes its reference, runs the student's function through
``call_on_copies`` (errors translated, inputs guarded against in-place
changes), names the mistake with ``diagnose`` from one table per exercise of
typical wrong answers (each computed from the inputs, compared at the check's
tolerance; one fallback text when none matches), and compares.

Where each notebook's checks live:

=========================================  ============================================
notebook                                   check module (``dpgcore.checks.``)
=========================================  ============================================
00-autodiff-and-gradient-checks            ``autodiff``
01-dpg-theorem                             ``dpg``
02-stochastic-to-deterministic             ``gaussian``
03-off-policy-dpg                          ``dpg``
04-lqr                                     ``linear_quadratic``
05-exploration-noise                       ``exploration``
06-ddpg-inverted-pendulum                  ``deep`` (6.1-6.3), ``updates`` (6.4)
07-td3-double-pendulum                     ``deep`` (7.1-7.4), ``updates`` (7.5)
08-overestimation                          ``bias``
09-search-and-mimic                        ``search_constraints``
10-action-constraints                      ``search_constraints``
11-distributional-critic                   ``distributional_checks``
12-d4pg                                    ``distributional_checks``
13-learning-from-pixels                    ``pixels_checks``
=========================================  ============================================

Each notebook ends with ``checks.summary``: every exercise's check again, without stopping at
the first that fails, and "k of n exercises pass" (:mod:`dpgcore.checks.summary`).
"""

from dpgcore.checks._base import call, call_on_copies, compare, diagnose, fail, passed
from dpgcore.checks.summary import summary
from dpgcore.checks.autodiff import central_difference, quadratic_form_gradient, softmax_transition_jacobian
from dpgcore.checks.bias import bias_fixed_point, clipped_double_bias, clipped_double_estimate, expected_max_of_two
from dpgcore.checks.bias import first_order_overestimate
from dpgcore.checks.deep import (
    actor_loss,
    actor_update_steps,
    clipped_double_q_target,
    polyak_update,
    smoothed_target_action,
    td3_target,
    td_target,
)
from dpgcore.checks.updates import ddpg_update, td3_update
from dpgcore.checks.gaussian import cubic_gap_constant, gaussian_expectation, gaussian_score
from dpgcore.checks.dpg import (
    action_value_gradient,
    assemble_dpg,
    compatible_weights,
    dropped_term,
    offpolicy_dpg,
    state_visitation,
    value_gradient,
)
from dpgcore.checks.exploration import ar1_stationary_variance, euler_stationary_variance, ou_exact_step, ou_variance_after_reset
from dpgcore.checks.distributional_checks import categorical_projection, closed_support, cramer_distance, nstep_target, priority_weights
from dpgcore.checks.linear_quadratic import lqr_gradient, lyapunov_fixed_point, natural_gradient_step, noisy_lqr_gradient
from dpgcore.checks.search_constraints import mimic_loss, project_reacher, reacher_lmo, search_target
from dpgcore.checks.pixels_checks import elbo, encode_observation, gaussian_kl, reparameterized_sample

__all__ = [
    "call",
    "call_on_copies",
    "compare",
    "diagnose",
    "fail",
    "passed",
    "summary",
    "central_difference",
    "quadratic_form_gradient",
    "softmax_transition_jacobian",
    "action_value_gradient",
    "state_visitation",
    "assemble_dpg",
    "gaussian_score",
    "gaussian_expectation",
    "dropped_term",
    "compatible_weights",
    "lyapunov_fixed_point",
    "lqr_gradient",
    "natural_gradient_step",
    "noisy_lqr_gradient",
    "value_gradient",
    "cubic_gap_constant",
    "offpolicy_dpg",
    "ou_exact_step",
    "ar1_stationary_variance",
    "euler_stationary_variance",
    "ou_variance_after_reset",
    "td_target",
    "actor_loss",
    "polyak_update",
    "clipped_double_q_target",
    "smoothed_target_action",
    "actor_update_steps",
    "td3_target",
    "ddpg_update",
    "td3_update",
    "clipped_double_estimate",
    "expected_max_of_two",
    "bias_fixed_point",
    "clipped_double_bias",
    "first_order_overestimate",
    "search_target",
    "mimic_loss",
    "project_reacher",
    "reacher_lmo",
    "categorical_projection",
    "cramer_distance",
    "closed_support",
    "nstep_target",
    "priority_weights",
    "gaussian_kl",
    "reparameterized_sample",
    "elbo",
    "encode_observation",
]
