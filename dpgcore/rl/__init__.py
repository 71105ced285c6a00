"""Deep deterministic policy gradients in JAX: DDPG and TD3 on MuJoCo pendulums.

One implementation of networks (``networks``), replay (``replay``) and the update
rule (``agent``: TD3 is DDPG with three switches), a fast host-side training
loop (``train``), Monte Carlo value estimates (``values``) and plots (``plots``).
Everything here is float32, although the theory modules turn JAX's x64 switch on
(``dpgcore._float64``): parameters, buffers and observations are created as float32.

Importing this package turns on JAX's persistent compilation cache (one setting,
``DPGCORE_COMPILE_CACHE``: see :mod:`dpgcore.rl.compile_cache`), so every process
that trains reuses what an earlier one compiled, and starts JAX's CPU backend with
one compute thread (``DPGCORE_XLA_THREADS``: see :mod:`dpgcore.rl.xla_threads`).
"""

from dpgcore import _float64  # noqa: F401  (the switch is global; rl stays float32 by explicit dtypes)
from dpgcore.rl import compile_cache, xla_threads

compile_cache.enable()
xla_threads.limit()

from dpgcore.rl.agent import AgentConfig, AgentState, agent_init, ddpg_config, td3_config, update, update_many, with_student_code
from dpgcore.rl.envs import SUPPORTED_ENVS, make_env
from dpgcore.rl.replay import Batch, ReplayBuffer, replay_add, replay_init, replay_sample
from dpgcore.rl.plots import curve_band, plot_learning_curves, plot_value_error
from dpgcore.rl.loop import TrainConfig, TrainResult, evaluate, train, train_many
from dpgcore.rl import d4pg, nstep, per  # noqa: E402  (D4PG: rl.d4pg.train_d4pg, rl.per.SumTree, rl.nstep.nstep_batch)

__all__ = [
    "AgentConfig", "AgentState", "agent_init", "ddpg_config", "td3_config", "update", "update_many", "with_student_code",
    "SUPPORTED_ENVS", "make_env", "Batch", "ReplayBuffer", "replay_add", "replay_init", "replay_sample",
    "TrainConfig", "TrainResult", "evaluate", "train", "train_many", "curve_band", "plot_learning_curves", "plot_value_error",
]
