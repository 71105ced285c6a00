"""``dpg-course train``: one training run from the command line, its record saved as JSON.

The parser lives with the other course tools (``dpgcore.course.cli``), which
import this module only when ``train`` is asked for.
"""

import json
from dataclasses import replace
from pathlib import Path

from dpgcore import _files, _validate
from dpgcore.rl.agent import ActorUpdate, ddpg_config, td3_config
from dpgcore.rl.envs import SUPPORTED_ENVS
from dpgcore.rl.loop import TrainConfig, train
from dpgcore.rl.runtime import setup

__all__ = ["train_command"]


def train_command(args) -> int:
    """``dpg-course train``: one run, curve printed, record saved as JSON.

    The environment and the agent are checked first, then the output path, both before training; the record is
    written atomically, so a failed write never replaces an earlier record with a truncated one.
    """
    setup()  # before anything computes: XLA's thread pool is made once per process (dpgcore.rl.runtime)
    _validate.seed(args.seed, "--seed")
    _validate.integer(args.steps, "--steps", 1)
    obs = args.obs
    if args.env not in SUPPORTED_ENVS:  # before --out is looked at: the run is refused whatever the output
        raise ValueError(f"--env: unknown environment {args.env!r}; the course supports {', '.join(SUPPORTED_ENVS)}")
    if args.algo == "d4pg":  # the same loop with D4PG's learner: categorical critic, n-step targets, prioritized replay
        from dpgcore.rl.d4pg import d4pg_config

        agent = d4pg_config(args.env)  # a ValueError for an environment without a known return support
    else:
        # the fourth switch (notebooks 09 and 10): each kind takes the flags it reads
        kind = args.actor_update
        how = (ActorUpdate("mimic", eta=args.mimic_eta, steps=args.mimic_steps) if kind == "mimic" else
               ActorUpdate("fw", alpha=args.fw_alpha, steps=args.mimic_steps) if kind == "fw" else ActorUpdate())
        if how.kind == "fw" and args.env != "ConstrainedReacher-v5":  # FWPO needs the Reacher set's linear maximisation oracle
            raise ValueError(f"--actor-update fw needs --env ConstrainedReacher-v5 (a set with a linear maximisation "
                             f"oracle), got {args.env!r}")
        # on ConstrainedReacher-v5 the actor's projection layer onto the set the environment enforces
        action_set = "reacher" if args.env == "ConstrainedReacher-v5" else "box"
        agent = replace(td3_config() if args.algo == "td3" else ddpg_config(), actor_update=how, action_set=action_set)
    out = _files.writable_file(
        Path(args.out or f"runs/{args.algo}-{args.env}{'' if obs == 'state' else '-' + obs}-{args.seed}.json"), "--out")
    eval_every = args.eval_every or max(1, min(2_500, args.steps // 10))
    config = TrainConfig(total_steps=args.steps, eval_every=eval_every, solve_threshold=args.threshold,
                         stop_at_threshold=bool(args.stop_at_threshold))
    obs_wrapper = None
    if obs != "state":  # pixels or their VAE encoding, plus the velocities (dpgcore.rl.pixel_envs)
        from dpgcore.rl.pixel_envs import make_observation_spec

        obs_wrapper = make_observation_spec(obs, seed=args.seed, env_id=args.env)
    result = train(args.env, agent, config, seed=args.seed, algo=args.algo, obs_wrapper=obs_wrapper)
    rec = result.record
    for step, ret in zip(rec["steps"], rec["eval_returns"]):
        print(f"step {step:7d}  mean return over {rec['train_config']['eval_episodes']} episodes {ret:10.1f}")
    print(f"{rec['wall_seconds']:.1f} s in all; {rec['env_steps_per_second']:.0f} env steps/s in training")
    if rec["solve_threshold"] is not None:
        if rec["steps_to_solve"] is None:
            print(f"not solved: no evaluation reached {rec['solve_threshold']:g}")
        else:
            since = "" if rec["process_seconds_to_solve"] is None else f", {rec['process_seconds_to_solve']:.1f} s from process start"
            print(f"solved (mean return >= {rec['solve_threshold']:g}) at step {rec['steps_to_solve']}: "
                  f"{rec['seconds_to_solve']:.1f} s into the run{since}")
    print(f"{rec['n_compilations']} programs compiled or read from the cache ({rec['n_cache_hits']} cache hits), "
          f"{rec['compile_seconds']:.1f} s")
    _files.atomic_write_text(out, json.dumps(rec, indent=1))
    print(f"wrote {out}")
    return 0
