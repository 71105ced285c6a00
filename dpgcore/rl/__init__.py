"""Deep deterministic policy gradients in JAX: DDPG, TD3, Search & Mimic, Frank-Wolfe, D4PG, on MuJoCo pendulums and Reacher.

One implementation of networks (``networks``), replay (uniform ``replay``, ``nstep``
windows, prioritized ``per``), the update rules (``agent``: TD3 is DDPG with three
switches; ``mimic``: a fourth, the actor learns by Search & Mimic or Frank-Wolfe, under
an action constraint or not; ``d4pg``: a categorical critic), each algorithm a config
whose ``learner(capacity)`` (``learner``) the one training loop runs (``train``), the
one sweep over runs and seeds (``train_many``, ``sweep``), evaluation, Monte Carlo
value estimates (``values``), the environments (``envs``, Reacher under the action
constraints ``constraints_env``, observations from pixels ``pixel_envs`` and the VAE that
encodes them ``vae``), and the labs' helpers (``lab``: what they measure, the sentences
they print, their plots). Everything here is float32, although the theory
modules turn JAX's x64 switch on (``dpgcore._float64``): parameters, buffers and
observations are created as float32.

Importing this package changes no global state of JAX or of the process. ``rl.setup()``
(:mod:`dpgcore.rl.runtime`), which a notebook's first cell, ``rl.train``, the sweep's
workers and ``dpg-course train`` call, turns on JAX's persistent compilation cache
(``DPGCORE_COMPILE_CACHE``), so every process that trains reuses what an earlier one
compiled, and starts JAX's CPU backend with one compute thread (``DPGCORE_XLA_THREADS``).
"""

from dpgcore import _float64  # noqa: F401  (the theory's switch, global; rl stays float32 by explicit dtypes)
from dpgcore.rl import d4pg, nstep, per  # noqa: E402, F401  (D4PG: rl.d4pg.d4pg_config, rl.per.SumTree, rl.nstep.nstep_batch)
from dpgcore.rl.agent import (
    ActorUpdate,
    AgentConfig,
    AgentState,
    agent_init,
    ddpg_config,
    td3_config,
    update,
    update_many,
    with_student_code,
)
from dpgcore.rl.envs import SUPPORTED_ENVS, make_env
from dpgcore.rl.lab.plots import curve_band, plot_learning_curves, plot_value_error
from dpgcore.rl.learner import Learner
from dpgcore.rl.loop import TrainConfig, TrainResult, evaluate, train
from dpgcore.rl.replay import Batch, ReplayBuffer, replay_add, replay_init, replay_sample
from dpgcore.rl.runtime import setup
from dpgcore.rl.sweep import Run, train_many

__all__ = [
    "ActorUpdate", "AgentConfig", "AgentState", "agent_init", "ddpg_config", "td3_config", "update", "update_many", "with_student_code",
    "SUPPORTED_ENVS", "make_env", "Batch", "ReplayBuffer", "replay_add", "replay_init", "replay_sample", "Learner",
    "TrainConfig", "TrainResult", "evaluate", "train", "train_many", "Run", "setup", "curve_band", "plot_learning_curves", "plot_value_error",
]
