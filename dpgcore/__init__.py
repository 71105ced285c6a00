"""dpgcore: the library behind the deterministic-policy-gradient course.

Theory modules (``gradcheck``, ``tabular``, ``lqr``, ``noise``,
``overestimation``) compute in float64, so importing dpgcore turns on JAX's
global x64 switch; the deep-RL package ``dpgcore.rl`` creates its arrays as
float32 explicitly.
"""

import jax

jax.config.update("jax_enable_x64", True)

from dpgcore import gradcheck, lqr, noise, overestimation, settings, tabular  # noqa: E402

__all__ = ["gradcheck", "lqr", "noise", "overestimation", "settings", "tabular"]
__version__ = "0.1.0"
