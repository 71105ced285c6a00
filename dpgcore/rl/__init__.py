"""Deep deterministic policy gradients in JAX: DDPG and TD3 on MuJoCo pendulums.

One implementation of networks (``networks``), replay (``replay``) and the update
rule (``agent``: TD3 is DDPG with three switches), a fast host-side training
loop (``train``), Monte Carlo value estimates (``values``) and plots (``plots``).
Everything here is float32, although ``dpgcore`` turns JAX's x64 switch on.
"""

from dpgcore.rl.agent import AgentConfig, AgentState, agent_init, ddpg_config, td3_config, update, update_many
from dpgcore.rl.envs import SUPPORTED_ENVS, make_env
from dpgcore.rl.replay import Batch, ReplayBuffer, replay_add, replay_init, replay_sample
from dpgcore.rl.plots import curve_band, plot_learning_curves
from dpgcore.rl.loop import TrainConfig, TrainResult, evaluate, train, train_many

__all__ = [
    "AgentConfig", "AgentState", "agent_init", "ddpg_config", "td3_config", "update", "update_many",
    "SUPPORTED_ENVS", "make_env", "Batch", "ReplayBuffer", "replay_add", "replay_init", "replay_sample",
    "TrainConfig", "TrainResult", "evaluate", "train", "train_many", "curve_band", "plot_learning_curves", "cli_train",
]


def cli_train(args) -> int:
    """``dpg-course train``: one run, curve printed, record saved as JSON."""
    import json
    from pathlib import Path

    agent = td3_config() if args.algo == "td3" else ddpg_config()
    eval_every = max(1, min(2_500, args.steps // 10))
    result = train(args.env, agent, TrainConfig(total_steps=args.steps, eval_every=eval_every), seed=args.seed, algo=args.algo)
    rec = result.record
    for step, ret in zip(rec["steps"], rec["eval_returns"]):
        print(f"step {step:7d}  mean return over {rec['train_config']['eval_episodes']} episodes {ret:10.1f}")
    print(f"{rec['wall_seconds']:.1f} s in all; {rec['env_steps_per_second']:.0f} env steps/s in training")
    out = Path(args.out or f"runs/{args.algo}-{args.env}-{args.seed}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rec, indent=1))
    print(f"wrote {out}")
    return 0
