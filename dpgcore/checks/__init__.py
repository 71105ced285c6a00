"""Exercise checks: one function per exercise, in the style of Gymnasium's ``check_env``.

Each check calls the student's function on the notebook's problem and on fresh
random inputs, prints one line when it is right, and raises ``AssertionError``
naming the exercise, the quantity, the worst element and the likeliest cause
when it is not. Every check is built the same way (:mod:`dpgcore.checks._base`):
its door (``@exercise_check``) looks at its arguments before any work; it then
computes its reference, runs the student's function through
``call_on_copies`` (errors translated, inputs guarded against in-place
changes), names the mistake with ``diagnose`` from one table per exercise of
typical wrong answers (each computed from the inputs, compared at the check's
tolerance; one fallback text when none matches), and compares.

Where each check lives: the check of an exercise is in the check module named after the library
module that holds the exercise's counterpart (the one its master declares beside ``points``), or its
reference where it declares none: ``dpgcore.checks.X`` for ``dpgcore.X``. A library package whose
checks would not fit one module (``tabular``, ``rl``) has a check package with one module per library
module (``dpgcore.checks.tabular.mdp`` for ``dpgcore.tabular.mdp``); ``rl.agent``'s checks are two
modules, its pieces and its whole update (``agent_update``). A test holds every check to this rule.

=========================================  ==================================================================
notebook                                   check module (``dpgcore.checks.``)
=========================================  ==================================================================
00-autodiff-and-gradient-checks            ``gradcheck``
01-dpg-theorem                             ``tabular.mdp`` (1.1, 1.2), ``tabular.gradient`` (1.3, 1.4)
02-stochastic-to-deterministic             ``tabular.gaussian``
03-off-policy-dpg                          ``tabular.offpolicy`` (3.1, 3.3), ``tabular.actor_critic`` (3.2)
04-lqr                                     ``lqr``
05-exploration-noise                       ``noise``
06-ddpg-inverted-pendulum                  ``rl.agent`` (6.1-6.3), ``rl.agent_update`` (6.4)
07-td3-double-pendulum                     ``rl.agent`` (7.1-7.4), ``rl.agent_update`` (7.5)
08-overestimation                          ``overestimation``
09-search-and-mimic                        ``searchmimic``
10-action-constraints                      ``constraints``
11-distributional-critic                   ``distributional``
12-d4pg                                    ``rl.nstep`` (12.1), ``rl.per`` (12.2), ``distributional`` (12.3)
13-learning-from-pixels                    ``pixels`` (13.1, 13.2, 13.5), ``rl.vae`` (13.3), ``rl.pixel_envs`` (13.4)
=========================================  ==================================================================

Each notebook ends with ``checks.summary``: every exercise's check again, without stopping at
the first that fails, and "k of n exercises pass" (:mod:`dpgcore.checks.summary`).
"""

from dpgcore.checks._base import call, call_on_copies, compare, diagnose, fail, passed
from dpgcore.checks.constraints import project_reacher, reacher_lmo, wedge_angle
from dpgcore.checks.distributional import (
    categorical_projection,
    closed_support,
    cramer_distance,
    nstep_distribution_target,
    variance_bound,
)
from dpgcore.checks.gradcheck import central_difference, quadratic_form_gradient, softmax_transition_jacobian
from dpgcore.checks.lqr import lqr_gradient, lyapunov_fixed_point, natural_gradient_step, noisy_lqr_gradient
from dpgcore.checks.noise import (
    ar1_stationary_variance,
    euler_stationary_variance,
    ou_exact_step,
    ou_variance_after_reset,
)
from dpgcore.checks.overestimation import (
    bias_fixed_point,
    clipped_double_bias,
    clipped_double_estimate,
    expected_max_of_two,
    first_order_overestimate,
)
from dpgcore.checks.pixels import baselined_score_variance, gaussian_kl, reparameterized_sample
from dpgcore.checks.rl.agent import (
    actor_loss,
    actor_update_steps,
    clipped_double_q_target,
    polyak_update,
    smoothed_target_action,
    td3_target,
    td_target,
)
from dpgcore.checks.rl.agent_update import ddpg_update, td3_update
from dpgcore.checks.rl.nstep import nstep_target
from dpgcore.checks.rl.per import priority_weights
from dpgcore.checks.rl.pixel_envs import encode_observation
from dpgcore.checks.rl.vae import elbo
from dpgcore.checks.searchmimic import mimic_displacement, mimic_loss, search_target
from dpgcore.checks.summary import summary
from dpgcore.checks.tabular.actor_critic import compatible_weights
from dpgcore.checks.tabular.gaussian import cubic_gap_constant, gaussian_expectation, gaussian_score
from dpgcore.checks.tabular.gradient import assemble_dpg, value_gradient
from dpgcore.checks.tabular.mdp import action_value_gradient, state_visitation
from dpgcore.checks.tabular.offpolicy import dropped_term, offpolicy_dpg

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
    "mimic_displacement",
    "project_reacher",
    "reacher_lmo",
    "wedge_angle",
    "categorical_projection",
    "cramer_distance",
    "closed_support",
    "variance_bound",
    "nstep_target",
    "priority_weights",
    "nstep_distribution_target",
    "gaussian_kl",
    "reparameterized_sample",
    "elbo",
    "encode_observation",
    "baselined_score_variance",
]
