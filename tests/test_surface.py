"""Walk the library's whole public surface with bad input: every door refuses it in one line that names the argument.

For every public name (each public module's ``__all__`` under ``dpgcore/``, the configs and other classes with
their public methods, the ``dpg-course`` subcommands' options and the ``DPGCORE_*`` settings), a small enumerator
of our own (:func:`bad_values`) derives bad values for each parameter from its name, its annotation and its
valid example (NaN, inf, negative, zero, huge, wrong type, wrong shape, None, as fit the parameter), and calls the
function with a valid example in every other argument (``GOOD_BY_NAME``, ``GOOD_BY_FUNCTION``: a small finite MDP,
an LQR, arrays of the right shape), so each case changes one argument. A case passes when the call raises a ValueError or TypeError whose
message is one line and names the parameter; a case marked ``finite`` (huge but finite entries) may instead
return, if what it returns holds no NaN or inf. Each case runs under a time limit (:data:`CASE_SECONDS`, by
SIGALRM) in a worker process with a memory limit (RLIMIT_AS): the cases of a group of modules share one worker
(``python tests/test_surface.py --child GROUP``), two workers run at once, and a worker that dies or hangs is
replaced, resuming after the case it was in.

New public names are walked automatically; a parameter without a valid example is itself a failure, naming what
to add to ``GOOD_BY_NAME``. Nothing is skipped silently: what is not walked is in ``NOT_WALKED`` and
``RECORD_KINDS`` with the reason, and a case that fails is exempted only by an entry in ``DELIBERATE`` (an input
accepted on purpose, with the reason), ``PENDING`` (a parameter of a module other people are changing now, with
the labels that failed; ``python tests/test_surface.py --pending --write`` remakes the table) or
``PENDING_THROUGH``. ``python tests/test_surface.py --walk [GROUP ...]`` prints what fails and the summary line.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "dpgcore"
CASE_SECONDS = 2.0  # a refusal takes milliseconds; a case still running after this is a hang
WORKERS = 2  # worker processes at once (the machine has 2 cores)
MEMORY_HEADROOM = 4 * 2**30  # address space a worker may map beyond what it holds after its imports
STALL_SECONDS = 30.0  # a worker silent this long (a case stuck in C code) is killed and replaced
TIMEOUTS_PER_FUNCTION = 1  # after this many, a function's other cases are not run (each would cost CASE_SECONDS)

# ---------------------------------------------------------------------------------------------- the exemptions

PENDING_REASON = "pending: module under concurrent change"
OUTSIDE_REASON = "pending: outside this walker's author's files (site, throughput, syllabus, _cluster, _files)"

# Inputs accepted on purpose: "qualified name:parameter:label" (fnmatch patterns) -> the reason.
DELIBERATE = {
    "dpgcore.rl.learner.Bound:config:*": "any value: Bound is functools.partial on the last argument, and what its "
                                         "function takes there is that function's door",
    "dpgcore.rl.loop.TrainConfig:eval_every:huge": "a limit, not work: past total_steps the run is evaluated once, at its end",
    "dpgcore.rl.loop.TrainConfig:warmup_steps:huge": "a limit, not work: past total_steps the run acts at random throughout "
                                                      "(its cost is total_steps's, priced by the buffer)",
    "dpgcore.overestimation.expected_max:n:huge": "E max of n normals is one integral whose cost does not grow with n",
    "dpgcore.overestimation.estimator_biases:n_actions:huge": "two integrals (expected_max), cost independent of n",
    "dpgcore.overestimation.predicted_toy_biases:n_actions:huge": "two integrals (expected_max), cost independent of n",
    "dpgcore.overestimation.predicted_toy_biases:n_samples:huge": "only sets the one-step noise reward_std / sqrt(N)",
    "dpgcore.settings.scaled:budget:huge": "a product of two numbers, nothing is allocated",
    "dpgcore.settings.scaled:minimum:huge": "a maximum of two numbers, nothing is allocated",
    "dpgcore.overestimation.noisy_q_iteration:n_samples:huge": "only sets the noise reward_std / sqrt(N); nothing grows with N",
    "dpgcore.tabular.offpolicy.behaviour_visitation:n_points:huge": "the quadrature's size, unused (not priced) when behaviour_sigma is None",
    "dpgcore.checks._base.compare:expected:shape": "the reference sets the shape: an answer of another shape is the exercise's "
                                                   "failure (CheckFailed, naming the exercise), not an argument error",
    "dpgcore.checks._base.compare:expected:big-entry": "a valid reference far from the answer: the exercise's failure "
                                                       "(CheckFailed) is the verdict",
    "dpgcore.checks._base.diagnose:expected:shape": "the reference sets the shape: an answer of another shape gets the "
                                                    "fallback message (the student's mistake), not an argument error",
    "dpgcore.settings.workers_per_job:jobs:huge": "a quotient of two numbers: at least one worker",
    "dpgcore.rl.lab.claims.count_phrase:n:huge": "a phrase about two numbers (\"2 of 10^12 seeds\"): nothing grows with n",
    "dpgcore.rl.lab.measures.zero_gradient:n_states:huge": "a limit, not work: at most the buffer's size states are drawn",
    "dpgcore.rl.nstep.nstep_batch:n:huge": "a limit, not work: windows stop at the buffer's written slots, so no window is "
                                           "longer than capacity / stride steps, and the loop stops there",
    "dpgcore.rl.nstep.nstep_targets:n:huge": "a limit, not work: windows stop at the end of the stream, priced by its length",
    "dpgcore.rl.per.beta_schedule:step:huge": "arithmetic on two numbers: past total_steps beta is 1",
    "dpgcore.rl.per.beta_schedule:total_steps:huge": "arithmetic on two numbers: nothing grows with total_steps",
    "dpgcore.rl.per.importance_weights:n_items:huge": "N cancels in the weights normalised by the buffer's largest: nothing "
                                                      "is allocated or computed that grows with it",
    "dpgcore.course.submission.check_timeout:timeout:huge": "a timeout is a limit, not work: 10^12 s allows a slow cell",
    "dpgcore.course.reports.format_table:width:huge": "messages are cut at width; a wide one cuts none",
    "dpgcore.course.syllabus.read_syllabus:path:missing": "a missing syllabus is an empty one: a site builds without it",
    "dpgcore.lqr.descent.optimal_gain:max_iter:huge": "a limit, not work: the iteration stops at the first stabilising gain",
    "dpgcore.noise.OrnsteinUhlenbeck.moments_after:k:huge": "a closed form in a^k: its cost does not grow with k",
    "dpgcore.constraints.project_box:high:inf-entry": "an infinite upper bound is a half-open box: the clip is exact",
    "dpgcore.searchmimic.regression_displacement:n_steps:huge": "a closed form in (1 - alpha lambda)^k: nothing iterated",
    "dpgcore.tabular.mdp.resolvent_solve:gamma:one": "gamma = 1 is the undiscounted resolvent, solvable for a substochastic P; "
                                                     "Exercise 1.4's check forms it for a stochastic P to name a missing discount",
}

# Cases failing in modules other people are changing now: "qualified name:parameter" -> the labels that failed
# when the table was made (``python tests/test_surface.py --pending`` prints it afresh). The labels are what to
# fix; the exemption covers the parameter, whose failing labels move with those modules' edits.
PENDING: dict[str, str] = {
# BEGIN PENDING
# END PENDING
}

# Pending in a module other people are changing, seen through a door this walker's author owns.
PENDING_THROUGH = {
}

# Parameters that are not walked, with the reason.
NOT_WALKED = {
    "*:self": "the instance",
    "dpgcore.checks._base.compare:yours": "the student's answer: a wrong one (NaN, another shape, strings) is the exercise's "
                                          "verdict, a CheckFailed naming the exercise, never an argument error",
    "dpgcore.checks._base.diagnose:yours": "the student's answer: any value gets a message (a named mistake or the fallback)",
    "dpgcore.course.execution.*:*": "the grader's per-notebook steps, called by grade() and the Dask task with what grade() checked",
    "dpgcore.course.scan.*:*": "writes the guard and check cells of a graded notebook from what grade() checked",
    "dpgcore.course.sandbox.*:*": "the bubblewrap command line of one graded notebook, built by the grader itself",
    "dpgcore.course.tripwire.wrap:*": "grader internals run inside a graded kernel; wrap() receives the grader's own values",
    "dpgcore.course.integrity.*:*": "runs inside a graded kernel, from the guard cell the grader writes",
    "dpgcore.course.attribution.*:*": "runs inside a graded kernel, fed by the integrity guard",
    **{f"dpgcore.rl.agent.{name}:*": "a piece of AgentCode (the exercises' formula), traced inside the jitted update with "
       "what the update built; the exercise's check feeds it" for name in
       ("td_target", "clipped_double_q_target", "smoothed_target_action", "actor_loss", "polyak_update")},
    **{f"dpgcore.rl.{name}:*": "traced inside the jitted update, with what the update built (checking there would "
       "run inside jax.jit)" for name in ("agent.critic_loss", "mimic.project_actions", "mimic.projected_actor_loss",
                                          "mimic.frank_wolfe_targets", "mimic.mimic_actor_step")},
    **{f"dpgcore.rl.learner.{name}:*": "a host piece of a Learner: rl.train calls it once per chunk with what the learner "
       "built (checking there would run inside the training loop)" for name in ("uniform_sample", "no_sampler", "no_write_back")},
    "dpgcore.rl.command.train_command:*": "the body of dpg-course train, walked through the command line (cli train:--...)",
}

# A kind of public name with no door of its own.
RECORD_KINDS = "NamedTuple records and exceptions are what the library returns or raises: built from validated values"


# ---------------------------------------------------------------------------------------------- the surface


def public_modules() -> list[str]:
    """Every module under dpgcore/ whose dotted name has no part starting with ``_`` (found without importing)."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        if "__pycache__" in parts or any(p.startswith("_") for p in parts):
            continue
        names.append(".".join(parts))
    return names


GROUPS = {  # module prefix -> worker group; the order of the dict is the order the groups are started
    "dpgcore.rl": "rl",
    "dpgcore.checks": "checks",
    "dpgcore.tabular": "tabular",
    "dpgcore.gradcheck": "tabular",
    "dpgcore.lqr": "lqr-noise",
    "dpgcore.noise": "lqr-noise",
    "dpgcore.overestimation": "lqr-noise",
    "dpgcore.settings": "lqr-noise",
    "dpgcore.constraints": "theory",
    "dpgcore.searchmimic": "theory",
    "dpgcore.distributional": "theory",
    "dpgcore.pixels": "theory",
    "dpgcore.course": "course",
}


def group_of(module: str) -> str:
    if module == "dpgcore":  # the package itself: its __all__ names modules
        return "course"
    for prefix, group in GROUPS.items():
        if module == prefix or module.startswith(prefix + "."):
            return group
    return "other"


def groups() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for module in public_modules():
        found.setdefault(group_of(module), []).append(module)
    found.setdefault("course", []).append("cli")  # the dpg-course subcommands
    return dict(sorted(found.items(), key=lambda kv: list(dict.fromkeys(GROUPS.values())).index(kv[0])
                       if kv[0] in GROUPS.values() else 99))


def exemption(case: str) -> tuple[str, str] | None:
    """``(kind, reason)`` for a failing case id ``qual:param:label`` that an exemption table covers, else None."""
    qual, param, label = case.rsplit(":", 2)
    for pattern, reason in DELIBERATE.items():
        if fnmatch.fnmatchcase(case, pattern):
            return "deliberate", reason
    # a pending parameter is exempt whatever its labels today: they move with the other helpers' edits and with
    # the machine's load (a case that timed out skips its function's others)
    if f"{qual}:{param}" in PENDING_THROUGH:
        return "pending", PENDING_THROUGH[f"{qual}:{param}"]
    if f"{qual}:{param}" in PENDING:
        return "pending", PENDING_REASON if not _outside(qual) else OUTSIDE_REASON
    return None


def _outside(qual: str) -> bool:
    return qual.startswith(("dpgcore.course.site", "dpgcore.course.throughput", "dpgcore.course.syllabus",
                            "dpgcore._cluster", "dpgcore._files", "cli site"))


# ---------------------------------------------------------------------------------------------- the test


def run_walk(only: list[str] | None = None) -> tuple[dict, dict, float]:
    """Every case's outcome ``{case: (outcome, detail)}``, what the workers walked (``targets``, ``records``, each
    group's seconds), and the wall time."""
    import shutil
    import tempfile

    start = time.perf_counter()
    scratch = Path(tempfile.mkdtemp(prefix="dpg-surface-"))  # the workers' folders, removed here whatever they did
    todo = [(g, None) for g in groups() if only is None or g in only]
    running: dict = {}
    outcomes: dict[str, tuple[str, str]] = {}
    counts: dict = {"targets": set(), "records": set(), "seconds": {}, "errors": []}
    selector = selectors.DefaultSelector()

    def launch(group, resume):
        folder = Path(tempfile.mkdtemp(prefix=f"{group}-", dir=scratch))
        argv = [sys.executable, str(Path(__file__).resolve()), "--child", group, "--tmp", str(folder)]
        argv += ["--resume", resume] if resume else []
        env = dict(os.environ, JAX_PLATFORMS="cpu", DPGCORE_XLA_THREADS="1", TQDM_DISABLE="1", PYTHONHASHSEED="0",
                   XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=ROOT,
                                start_new_session=True)  # its own process group: whatever a case started dies with it
        os.set_blocking(proc.stdout.fileno(), False)
        running[proc] = {"group": group, "buffer": b"", "current": None, "last": resume, "seen": time.monotonic()}
        selector.register(proc.stdout, selectors.EVENT_READ, proc)

    def finish(proc, reason):
        info = running.pop(proc)
        selector.unregister(proc.stdout)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the worker's group: a kernel or trainer a stopped case left behind
        except ProcessLookupError:
            pass
        proc.wait()
        if info["current"] is not None:  # the worker died or hung inside a case: record it, resume after it
            outcomes[info["current"]] = (reason, f"worker {reason} (exit {proc.returncode}) inside this case")
            todo.insert(0, (info["group"], info["current"]))
        elif not info.get("done") and info["last"] is not None:  # died between cases: resume after the last one
            todo.insert(0, (info["group"], info["last"]))
        elif not info.get("done"):
            counts["errors"].append(f"{info['group']}: worker exited {proc.returncode} before its first case")

    try:
        _drive(todo, running, launch, finish, selector, outcomes, counts)
    finally:
        for proc in list(running):
            finish(proc, "stopped")
        shutil.rmtree(scratch, ignore_errors=True)
    return outcomes, counts, time.perf_counter() - start


def _drive(todo, running, launch, finish, selector, outcomes, counts) -> None:
    while todo or running:
        while todo and len(running) < WORKERS:
            launch(*todo.pop(0))
        for item, _ in selector.select(timeout=1.0):
            proc = item.data
            info = running[proc]
            chunk = proc.stdout.read() or b""
            info["buffer"] += chunk
            info["seen"] = time.monotonic()
            *lines, info["buffer"] = info["buffer"].split(b"\n")
            for line in lines:
                if not line.startswith(b"{"):
                    continue
                msg = json.loads(line)
                if "start" in msg:
                    info["current"] = msg["start"]
                elif "case" in msg:
                    outcomes[msg["case"]] = (msg["outcome"], msg["detail"])
                    info["current"], info["last"] = None, msg["case"]
                elif "target" in msg:
                    counts["targets"].add(msg["target"])
                elif "record" in msg:
                    counts["records"].add(msg["record"])
                elif "seconds" in msg:
                    info["done"] = True
                    counts["seconds"][info["group"]] = counts["seconds"].get(info["group"], 0.0) + msg["seconds"]
            if not chunk and proc.poll() is not None:
                finish(proc, "crashed")
        for proc, info in list(running.items()):
            if time.monotonic() - info["seen"] > STALL_SECONDS:
                finish(proc, "hung")


def summarise(outcomes: dict, counts: dict) -> tuple[list[str], list[str], dict]:
    failing, stale, tally = [], [], {"cases": len(outcomes), "passed": 0, "deliberate": 0, "pending": 0}
    for case, (outcome, detail) in sorted(outcomes.items()):
        if outcome == "ok":
            tally["passed"] += 1
            if any(fnmatch.fnmatchcase(case, p) for p in DELIBERATE if not p.endswith(":*")):
                stale.append(f"{case}: refused now; remove it from DELIBERATE")
            continue
        exempt = exemption(case)
        if exempt:
            tally[exempt[0]] += 1
        else:
            failing.append(f"{case}: {outcome}: {detail}")
    return failing, stale, tally


def summary_line(counts: dict, tally: dict, failing: list, seconds: float) -> str:
    per_group = ", ".join(f"{g} {s:.0f} s" for g, s in sorted(counts["seconds"].items()))
    return (f"surface walk: {len(counts['targets'])} public functions, methods and subcommands ({len(counts['records'])} "
            f"records not walked), {tally['cases']} cases: {tally['passed']} refused in one line naming the argument, "
            f"{tally['deliberate']} accepted on purpose (DELIBERATE, {len(DELIBERATE)} entries), {tally['pending']} pending "
            f"in modules under change (PENDING, {len(PENDING) + len(PENDING_THROUGH)} parameters); {len(failing)} failing; {seconds:.1f} s wall "
            f"with {WORKERS} workers (worker time: {per_group})")


def test_every_public_door_refuses_bad_input_in_one_line_naming_the_argument():
    outcomes, counts, seconds = run_walk()
    failing, stale, tally = summarise(outcomes, counts)
    print("\n" + summary_line(counts, tally, failing, seconds))
    for line in stale:
        print("stale exemption:", line)
    assert not counts["errors"], "workers that did not report: " + "; ".join(counts["errors"])
    assert not failing, f"{len(failing)} bad inputs not refused in one line naming the argument:\n" + "\n".join(failing[:80])


# ---------------------------------------------------------------------------------------------- the enumerator
# Everything below runs in the worker processes; nothing here is imported by pytest's own process.

NAN, INF, HUGE = float("nan"), float("inf"), 10**12

# What a parameter is, by name, when its valid example does not say (an array example makes it an array).
COUNT = set("""n m k_steps n_states action_dim obs_dim n_steps horizon n_episodes n_rollouts n_points n_fields n_features
n_actions n_samples n_iter n_replicas max_iter n_atoms n_step capacity batch_size eval_every jobs copies n_frames
latent_dim image_size n_starts n_iterations n_critics n_actors n_updates steps vae_steps total_steps chunk
eval_episodes n_items budget width value_horizon mimic_steps n_nodes hidden_units stride total n_envs""".split())
COUNT0 = set("max_lag k burn_in minimum value_states warmup_steps sim_state_dim step_index".split())
POSITIVE = set("""eps rtol tol dt theta learning_rate lr actor_lr critic_lr step length_scale timeout seconds radius radius2
slab factor target spectral_scale obs_sigma scale_factor""".split())
NONNEG = set("""sigma sigma1 sigma2 reward_std amplitude exploration_sigma behaviour_sigma coupling noise_clip distance penalty
start_scale priority_eps std policy_noise""".split())
UNIT = set("tau alpha beta beta0 fw_alpha p cart_spread".split())
REAL = set("mu mu1 mu2 b0 reward_mean v_min v_max threshold low high mimic_eta eta c tolerance baseline".split())
BOOL = set("""off_policy transpose gradient sandbox private quiet progress stop_at_threshold prioritized check
target_actor""".split())
CHOICE = set("method action_set kind obs exploration replay_action edition algo actor_update".split())
STRING = set("""source where name label who student master_name module_name attr noun ylabel text plan_json address
env_id name_a name_b""".split())
CALLABLE = set("""f fn df policy reward transition project actor_fn critic_fn student_fn measure verify explain describe
callback after""".split())
PATH_IN = set("masters released submissions path root executed syllabus given notebooks".split())
PATH_OUT = set("out out_dir workdir folder dir".split())
KINDS = [(COUNT, "count"), (COUNT0, "count0"), (POSITIVE, "positive"), (NONNEG, "nonneg"), (UNIT, "unit"),
         (REAL, "real"), (BOOL, "bool"), (CHOICE, "choice"), (STRING, "string"), (CALLABLE, "callable"),
         (PATH_IN, "path_in"), (PATH_OUT, "path_out"), ({"seed"}, "seed"), ({"key"}, "key"), ({"gamma"}, "discount"),
         ({"rho"}, "correlation")]

# Where a function's parameter means something else than its name says elsewhere ("qual:param" patterns).
KIND_BY_FUNCTION = {
    "dpgcore.tabular.actor_critic.ActorCriticConfig:*_sigma": "nonneg",
    "dpgcore.tabular.mdp.action_value:s": "count0",
    "dpgcore.tabular.*:sigma": "positive",
    "dpgcore.tabular.*:behaviour_sigma": "positive",
    "dpgcore.tabular.*:gamma": "discount_open",
    "dpgcore.tabular.gradient.tanh_linear_policy:scale": "positive",
    "dpgcore.lqr.*:gamma": "discount_closed",
    "dpgcore.lqr.problem.random_lqr:gamma": "discount_closed",
    "dpgcore.noise.perturb_params:scale": "nonneg",
    "dpgcore.noise.*.sample:n_steps": "count",
    "dpgcore.noise.*.sample:shape": "shape",
    "dpgcore.noise.*.autocorrelation:lags": "lags",
    "dpgcore.noise.*.autocovariance:lags": "lags",
    "dpgcore.noise.displacement_variance:process": "object",
    "dpgcore.overestimation.bias_*:c": "nonneg",
    "dpgcore.overestimation.*:gamma": "discount_open",
    "dpgcore.overestimation.noisy_q_iteration:burn_in": "count0",
    "dpgcore.settings.scaled:minimum": "count0",
    "dpgcore.settings.scaled:budget": "count0",
    "dpgcore.course.*:timeout": "positive",
    "dpgcore.course.*:jobs": "count_cheap",
    "dpgcore.course.paths.*:given": "path_any",
    "dpgcore.course.reports.*:path": "path_out",
    "dpgcore.course.*:rows": "rows",
    "dpgcore.course.*:targets": "targets",
    "dpgcore.course.*:tasks": "tasks",
    "dpgcore.course.*:scheduler": "string",
    "dpgcore.course.*:nb": "notebook",
    "dpgcore.course.*:master": "notebook",
    "dpgcore.course.*:submission": "notebook",
    "dpgcore.course.*:reference": "notebook",
    "dpgcore.course.*:raw": "raw",
    "dpgcore.course.*:cell": "object",
    "dpgcore.course.*:today": "object",
    "dpgcore.course.*:name": "string",
    "dpgcore.course.submission.find_master:masters": "path_in",
    "dpgcore.course.workspace.update:folder": "path_out",
    "dpgcore.checks.*:student_fn": "callable",
    "dpgcore.distributional.operators.categorical_action_value:s": "count0",
    "dpgcore.distributional.operators.sample_returns:state": "count0",
    "dpgcore.searchmimic.regression_displacement:n_steps": "count0",
    "dpgcore.rl.loop.train:algo": "string",
    "dpgcore.rl.mimic.ActorUpdate:adam_eps": "nonneg",
    "dpgcore.checks._base.*:rtol": "nonneg",  # 0 compares exactly (integer counters)
    "dpgcore.rl.replay.replay_sample:shape": "shape",
    "dpgcore.rl.per.PrioritizedSampler.sample:shape": "shape",
    "dpgcore.rl.per.beta_schedule:step": "count0",
    "dpgcore.rl.replay.replay_add:reward": "real",
}


# Array parameters of any shape (a wrong shape is not a bad value there).
ANY_SHAPE = ["dpgcore.gradcheck.*:x", "dpgcore.constraints.project_ball:x", "dpgcore.searchmimic.regression_displacement:jacobians",
             "dpgcore.pixels.frames_to_inputs:frames",
             "dpgcore.pixels.pathwise_gradient_samples:eps", "dpgcore.pixels.score_function_samples:eps",
             "dpgcore.distributional.operators.closed_support_bounds:rewards", "dpgcore.noise.autocorrelation:x", "dpgcore.noise.displacement:noise_path",
             "dpgcore.overestimation.value_overestimate:alphas", "dpgcore.overestimation.expected_squared_field_gradient:frequencies",
             "dpgcore.tabular.gradient.tanh_linear_policy:features", "dpgcore.noise.perturb_params:params",
             "dpgcore.noise.*.sample:x0", "dpgcore.rl.per.SumTree.get:idx", "dpgcore.rl.per.SumTree.find:u",
             "dpgcore.rl.per.PrioritizedSampler.add:idx", "dpgcore.rl.per.importance_weights:probs",
             "dpgcore.rl.nstep.nstep_batch:idx", "dpgcore.rl.vae.train_vae:frames"]


def kind_of(qual: str, pname: str, annotation: str, example) -> str:
    for pattern, kind in KIND_BY_FUNCTION.items():
        if fnmatch.fnmatchcase(f"{qual}:{pname}", pattern):
            return kind
    if _array_like(example):
        return "array_any" if any(fnmatch.fnmatchcase(f"{qual}:{pname}", p) for p in ANY_SHAPE) else "array"
    for names, kind in KINDS:
        if pname in names:
            return kind
    if isinstance(example, bool) or annotation == "bool":
        return "bool"
    if isinstance(example, int) or annotation in ("int", "int | None"):
        return "count"
    if isinstance(example, float) or annotation in ("float", "float | None"):
        return "real"
    if isinstance(example, str) or annotation in ("str", "str | None"):
        return "string"
    if callable(example) and not isinstance(example, type) or "Callable" in annotation:
        return "callable"
    return "object"


def _array_like(value) -> bool:
    import numpy as np

    return (hasattr(value, "shape") and hasattr(value, "dtype") and np.ndim(value) >= 1
            and getattr(value.dtype, "kind", "") in "iufb")


# Bad values no type implies: the mathematical preconditions of issue 30 ("qual:param" -> label, value thunk).
EXTRA_BAD = {
    "dpgcore.noise.autocorrelation:x": [("constant", lambda ex: ex.np.ones(50))],
    "dpgcore.lqr.problem.lyapunov:F": [("unstable", lambda ex: 2.0 * ex.np.eye(2))],
    "dpgcore.lqr.problem.lyapunov:M": [("asymmetric", lambda ex: ex.np.array([[1.0, 2.0], [0.0, 1.0]]))],
    "dpgcore.lqr.problem.cost:K": [("unstable", lambda ex: 100.0 * ex.np.ones((1, 2)))],
    "dpgcore.lqr.descent.descend:K0": [("unstable", lambda ex: 100.0 * ex.np.ones((1, 2)))],
    "dpgcore.lqr.descent.descend:step": [("diverging", lambda ex: 1e3)],
    "dpgcore.tabular.mdp.FiniteMDP:transition": [("one-too-long", lambda ex: lambda s, a: ex.jnp.full(4, 0.25))],
    "dpgcore.tabular.mdp.FiniteMDP:reward": [("vector", lambda ex: lambda s, a: a)],
    "dpgcore.tabular.mdp.FiniteMDP:mu0": [("not-a-distribution", lambda ex: ex.np.array([0.5, 0.5, 0.5]))],
    "dpgcore.tabular.gradient.gradient_ascent:learning_rate": [("diverging", lambda ex: 1e12)],
    "dpgcore.tabular.offpolicy.offpolicy_objective:d_behaviour": [("not-a-distribution", lambda ex: ex.np.ones(3))],
}


def bad_values(kind: str, optional: bool, example, ex) -> list[tuple[str, object, str]]:
    """``(label, value, expect)`` for one parameter: ``expect`` is "refuse", or "finite" (refuse, or return finite)."""
    import numpy as np

    out: list[tuple[str, object, str]] = []

    def add(label, value, expect="refuse"):
        out.append((label, value, expect))

    if kind in ("count", "count0", "count_cheap"):
        if kind in ("count", "count_cheap"):
            add("zero", 0)
        add("neg", -1), add("float", 1.5), add("nan", NAN), add("str", "a")
        if kind != "count_cheap":
            add("huge", HUGE)
    elif kind == "seed":
        add("neg", -1), add("float", 1.5), add("str", "0"), add("huge", 2**64)
    elif kind == "key":
        add("int", 0), add("str", "a")
    elif kind in ("real", "positive", "nonneg"):
        add("nan", NAN), add("inf", INF), add("str", "a"), add("list", [1.0, 2.0])
        if kind in ("positive", "nonneg"):
            add("neg", -1.0)
        if kind == "positive":
            add("zero", 0.0)
    elif kind in ("unit", "discount", "discount_open", "discount_closed", "correlation"):
        add("nan", NAN), add("str", "a"), add("above", 1.5)
        add("below", -1.5 if kind == "correlation" else -0.1)
        if kind == "discount_open":
            add("one", 1.0)
    elif kind == "bool":
        add("str", "no"), add("int", 2)
    elif kind == "choice":
        add("unknown", "nope"), add("int", 3)
    elif kind == "string":
        add("int", 3), add("bytes", b"x")
    elif kind == "callable":
        add("not-callable", 3)
    elif kind == "path_in":
        add("int", 3), add("empty", ""), add("missing", str(ex.tmp / "missing" / "x"))
    elif kind == "path_any":
        add("int", 3), add("empty", "")
    elif kind == "path_out":
        add("int", 3), add("empty", ""), add("under-file", str(ex.a_file / "sub"))
    elif kind in ("array", "array_any"):
        arr = np.asarray(example)
        floats = arr.astype(np.float64)
        if floats.size:
            for label, v in (("nan-entry", NAN), ("inf-entry", INF)):
                bad = floats.copy()
                bad.reshape(-1)[0] = v
                add(label, bad)
        if kind == "array":  # array_any: any shape is valid
            add("shape", np.zeros(arr.shape[:-1] + (arr.shape[-1] + 1,), dtype=arr.dtype) if arr.ndim else np.zeros(2))
        add("strings", np.full(arr.shape, "a"))
        if arr.dtype.kind == "f":
            add("big-entry", np.where(floats == 0, 1e200, floats * 1e200), "finite")
    elif kind == "shape":
        add("neg", (-1,)), add("float", (1.5,)), add("str", "a"), add("huge", (HUGE, HUGE))
    elif kind == "lags":
        add("float", np.array([0.5])), add("nan-entry", np.array([NAN])), add("str", "a")
    elif kind in ("rows", "targets", "tasks"):
        add("int", 3), add("entries", [3])
    elif kind == "notebook":
        add("int", 3), add("dict", {"cells": 3})
    elif kind == "raw":
        add("int", 3)
    else:  # an object: a problem, a config, a state
        add("int", 3), add("str", "a")
    if not optional:
        add("none", None)
    return out


# ---------------------------------------------------------------------------------------------- valid examples


class Examples:
    """Valid arguments, built on first use and kept (an MDP compiles once); arrays are handed out as copies."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self._cache: dict = {}

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if name not in self._cache:
            self._cache[name] = getattr(type(self), "make_" + name)(self)
        value = self._cache[name]
        return value.copy() if type(value).__name__ == "ndarray" else value

    # theory
    def make_np(self):
        import numpy as np

        return np

    def make_jnp(self):
        import jax.numpy as jnp

        return jnp

    def make_mdp(self):
        from dpgcore import tabular

        return tabular.random_mdp(seed=0, n_states=3, action_dim=2)

    def make_actions(self):
        return self.np.full((3, 2), 0.1)

    def make_key(self):
        import jax

        return jax.random.key(0)

    def make_rng(self):
        return self.np.random.default_rng(0)

    def make_features(self):
        return self.np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])

    def make_policy(self):
        from dpgcore import tabular

        return tabular.tanh_linear_policy(self.features)

    def make_theta(self):
        return self.np.full((2, 2), 0.1)

    def make_prob(self):
        from dpgcore import lqr

        return lqr.random_lqr(seed=0, n=2, m=1)

    def make_K(self):
        from dpgcore import lqr

        return self.np.asarray(lqr.optimal_gain(self.prob))

    def make_field(self):
        from dpgcore import overestimation

        return overestimation.fourier_field(self.key, 3, 2)

    def make_ou(self):
        from dpgcore import noise

        return noise.OrnsteinUhlenbeck()

    def make_path(self):
        return self.np.asarray(self.ou.sample(self.key, 50))

    # the course: a tiny master, its release, a submission folder, a file to put things under
    def make_master_nb(self):
        import nbformat

        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_markdown_cell("# Tiny"),
                    nbformat.v4.new_code_cell("def answer():\n    ### BEGIN SOLUTION Exercise 0.1\n    return 1\n    ### END SOLUTION"),
                    nbformat.v4.new_code_cell("# Check Exercise 0.1\nassert answer() == 1",
                                              metadata={"tags": ["check"], "points": 1})]
        return nb

    def make_masters(self):
        import nbformat

        folder = self.tmp / "masters"
        folder.mkdir(exist_ok=True)
        nbformat.write(self.master_nb, folder / "00-tiny.ipynb")
        return folder

    def make_released(self):
        from dpgcore.course import release

        out = self.tmp / "released"
        release.release_all(self.masters, out)
        return out

    def make_submissions(self):
        import shutil

        folder = self.tmp / "submissions" / "alice"
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copy(self.released / "00-tiny.ipynb", folder / "00-tiny.ipynb")
        return folder.parent

    def make_notebook_file(self):
        return self.submissions / "alice" / "00-tiny.ipynb"

    def make_a_file(self):
        path = self.tmp / "a-file"
        path.write_text("x")
        return path

    def make_rows(self):
        from dpgcore.course.submission import GradeRow

        return [GradeRow("alice", "00-tiny.ipynb", "0.1", 1, 1, "passed", "", 1.0)]

    def make_out_dir(self):
        folder = self.tmp / f"out-{len(self._cache)}"
        return folder

    # rl
    def make_agent_config(self):
        from dpgcore import rl

        return rl.td3_config(hidden=(8, 8), batch_size=4)

    def make_state(self):
        from dpgcore import rl

        return rl.agent_init(self.key, 3, 1, self.np.array([-1.0]), self.np.array([1.0]), self.agent_config)

    def make_buf(self):
        from dpgcore import rl

        buf = rl.replay_init(16, 3, 1)
        for _ in range(6):
            buf = rl.replay_add(buf, self.np.ones(3), self.np.zeros(1), 1.0, self.np.ones(3), False, False)
        return buf

    def make_batch(self):
        from dpgcore import rl

        return rl.replay_sample(self.buf, self.rng, (4,))

    def make_params(self):
        from dpgcore.rl import networks

        return networks.mlp_init(self.key, [3, 8, 1])

    def make_d4pg_config(self):
        from dpgcore.rl import d4pg

        return d4pg.d4pg_config("InvertedPendulum-v5", hidden=(8, 8), batch_size=4)

    def make_d4pg_state(self):
        from dpgcore.rl import d4pg

        return d4pg.d4pg_init(self.key, 3, 1, self.np.array([-1.0]), self.np.array([1.0]), self.d4pg_config)

    def make_train_config(self):
        from dpgcore import rl

        return rl.TrainConfig(total_steps=20, warmup_steps=10, chunk=5, eval_every=10, eval_episodes=1, progress=False)

    def make_pendulum_env(self):
        from dpgcore import rl

        env = rl.make_env("InvertedPendulum-v5")
        env.reset(seed=0)
        return env

    def make_reacher_env(self):
        import gymnasium as gym

        env = gym.make("Reacher-v5")
        env.reset(seed=0)
        return env

    def make_pendulum_state(self):  # an agent for InvertedPendulum-v5's 4-d observations
        from dpgcore import rl

        return rl.agent_init(self.key, 4, 1, self.np.array([-3.0]), self.np.array([3.0]), self.agent_config)

    def make_reacher_result(self):  # a TrainResult as rl.train returns it for ConstrainedReacher-v5 (10-d obs, 2-d actions)
        from dpgcore import rl

        buf = rl.replay_init(8, 10, 2)
        for _ in range(4):
            buf = rl.replay_add(buf, self.np.zeros(10), self.np.zeros(2), 1.0, self.np.zeros(10), False, False)
        state = rl.agent_init(self.key, 10, 2, -self.np.ones(2), self.np.ones(2), self.agent_config)
        record = {"seed": 0, "env": "ConstrainedReacher-v5", "agent_config": {"action_set": "reacher"}}
        return rl.TrainResult(record, state, buf)

    def make_pendulum_buf(self):  # with simulator states, for Monte Carlo rollouts
        from dpgcore import rl

        buf = rl.replay_init(16, 4, 1, 4)
        for _ in range(6):
            buf = rl.replay_add(buf, self.np.zeros(4), self.np.zeros(1), 1.0, self.np.zeros(4), False, False, self.np.zeros(4))
        return buf


def _ex(attr: str, transform=None):
    """A baseline taken from :class:`Examples` (``transform`` applied)."""
    return lambda ex: getattr(ex, attr) if transform is None else transform(getattr(ex, attr))


def _v(value):
    """A baseline that is a constant."""
    import copy

    return lambda ex: copy.deepcopy(value)


def _np(expr: str):
    """A baseline array from a numpy expression (``_np("np.ones(3)")``)."""
    return lambda ex: eval(expr, {"np": ex.np, "jnp": ex.jnp})


OMIT = object()  # use the parameter's default

GOOD_BY_NAME = {
    # theory
    "mdp": _ex("mdp"), "actions": _ex("actions"), "actions0": _ex("actions"), "behaviour_actions": _ex("actions"),
    "query_actions": _ex("actions"), "target_actions": _ex("actions"), "key": _ex("key"), "rng": _ex("rng"),
    "prob": _ex("prob"), "K": _ex("K"), "K0": _ex("K"), "field": _ex("field"), "policy": _ex("policy"),
    "theta": _ex("theta"), "features": _ex("features"), "x": _np("np.array([0.3, -0.2, 0.5])"),
    "f": _v(lambda x: float((__import__("numpy").asarray(x) ** 2).sum())),
    "grad_f": _v(lambda x: 2 * __import__("numpy").asarray(x)), "actual": _np("np.array([1.0, 2.0])"),
    "expected": _np("np.array([1.0, 2.1])"), "sigma": _v(0.3), "horizon": _v(3), "n_episodes": _v(4),
    "n_rollouts": _v(4), "n_steps": _v(3), "n_iter": _v(5), "gamma": _v(0.9), "n": _v(3), "m": _v(1), "c": _v(0.56),
    "mu1": _v(0.0), "mu2": _v(0.5), "sigma1": _v(1.0), "sigma2": _v(2.0), "n_actions": _v(2), "reward_std": _v(1.0),
    "n_samples": _v(4), "n_states": _v(3), "action_dim": _v(2), "amplitude": _v(0.3),
    "frequencies": _ex("field", lambda f: __import__("numpy").asarray(f.frequencies)),
    "alphas": _np("np.array([0.1, 0.01])"), "d_behaviour": _np("np.full(3, 1 / 3)"), "s": _v(1),
    "a": _np("np.zeros(2)"), "u": _np("np.zeros(1)"), "F": _np("0.5 * np.eye(2)"), "M": _np("np.eye(2)"),
    "P": _np("np.full((3, 3), 1 / 3)"), "b": _np("np.ones(3)"), "process": _ex("ou"), "dt": _v(0.01),
    "noise_path": _np("np.ones(5)"), "max_lag": _v(3), "params": _np("[np.ones(2), np.zeros((2, 2))]"),
    "scale": _v(0.1), "perturbed_actions": _np("np.full((3, 2), 0.2)"), "distance": _v(0.2), "target": _v(0.1),
    "state": _ex("state"), "lags": _np("np.arange(3)"), "k": _v(3), "budget": _v(100), "jobs": _v(2),
    # the course
    "source": _v("x = 1\n### BEGIN SOLUTION Exercise 0.1\ny = 2\n### END SOLUTION\n"), "nb": _ex("master_nb"),
    "master": _ex("master_nb"), "submission": _ex("master_nb"), "masters": _ex("masters"), "out": _ex("out_dir"),
    "rows": _ex("rows"), "student": _v("alice"), "folder": _ex("out_dir"), "label": _v("0.1"),
    "submissions": _ex("submissions"), "timeout": _v(300), "released": _ex("released"), "root": _ex("submissions"),
    "targets": _ex("notebook_file", lambda p: [str(p)]), "path": _ex("notebook_file"), "out_dir": _ex("out_dir"),
    "notebooks": _ex("notebook_file", lambda p: [p]), "raw": _ex("master_nb", lambda nb: __import__("json").dumps(nb)),
    "cell": _ex("master_nb", lambda nb: nb.cells[2]),
    # rl
    "config": _ex("agent_config"), "agent_config": _ex("agent_config"), "buf": _ex("buf"), "buffer": _ex("buf"),
    "batch": _ex("batch"), "obs": _np("np.ones((4, 3), dtype=np.float32)"), "action": _np("np.zeros((4, 1), dtype=np.float32)"),
    "env_id": _v("InvertedPendulum-v5"), "obs_dim": _v(3), "capacity": _v(16), "reward": _np("np.ones(4, dtype=np.float32)"),
    "terminated": _np("np.zeros(4, dtype=bool)"), "truncated": _np("np.zeros(4, dtype=bool)"),
    "next_obs": _np("np.ones((4, 3), dtype=np.float32)"), "action_low": _np("np.array([-1.0])"),
    "action_high": _np("np.array([1.0])"), "tau": _v(0.01), "seeds": _v([0]), "records": _v([]), "runs": _v({}),
    "threshold": _v(100.0), "student_fn": _v(lambda *args, **kwargs: 0.0),
}

# a training record, as rl.train returns it (the fields the labs' claims and plots read)
_RECORD = {"steps": [10, 20], "eval_returns": [1.0, 2.0], "seed": 0, "q_estimates": [1.0, 2.0], "mc_returns": [0.5, 1.5]}


def _call(module: str, name: str, *args, **kwargs):
    """A baseline built by a library function (``_call("dpgcore.constraints", "quadratic_bandit", ...)``)."""
    import importlib

    return lambda ex: getattr(importlib.import_module(module), name)(*args, **kwargs)


GOOD_BY_FUNCTION = {
    # rl: the run's own config where "config" means a TrainConfig; D4PG's agent; a two-dimensional (Reacher) agent
    "dpgcore.rl.loop.train": {"config": _ex("train_config")},
    "dpgcore.rl.sweep.train_many": {"config": _ex("train_config"), "runs": _ex("agent_config", lambda c: {"a": c}),
                                    "workers": _v(1), "progress": _v(False)},
    "dpgcore.rl.loop.evaluate": {
        "actor": _ex("key", lambda k: __import__("dpgcore.rl.networks", fromlist=["x"]).host_params(
            __import__("dpgcore.rl.networks", fromlist=["x"]).actor_init(k, 4, 1, (8, 8)))),
        "action_scale": _np("np.ones(1)"), "action_offset": _np("np.zeros(1)"), "n_episodes": _v(2)},
    "dpgcore.rl.learner.Bound": {"fn": _v(len)},
    "dpgcore.rl.d4pg.project_to_support": {"atoms": _np("np.linspace(-1.0, 11.0, 20).reshape(4, 5)"),
                                           "probs": _np("np.full((4, 5), 0.2)"), "support": _np("np.linspace(0.0, 10.0, 11)")},
    "dpgcore.rl.d4pg.*": {"config": _ex("d4pg_config"), "state": _ex("d4pg_state"), "action_dim": _v(1)},
    "dpgcore.rl.agent.agent_init": {"action_dim": _v(1)},
    "dpgcore.rl.mimic.zero_gradient_fraction": {"state": _ex("key", lambda k: __import__("dpgcore.rl.agent", fromlist=["x"]).agent_init(
        k, 3, 2, [-1.0, -1.0], [1.0, 1.0], __import__("dpgcore.rl.agent", fromlist=["x"]).ddpg_config(hidden=(8, 8))))},
    # modules other helpers own: valid examples, so that what fails there is theirs, not a bad baseline's
    "dpgcore.constraints.*": {
        "x": _np("np.array([0.05, 0.02])"), "g": _np("np.array([1.0, 0.5])"), "low": _np("np.array([-1.0, -1.0])"),
        "high": _np("np.array([1.0, 1.0])"), "radius": _v(1.0), "a_star": _np("np.array([0.2, 0.1])"),
        "bandit": _call("dpgcore.constraints", "quadratic_bandit", __import__("numpy").array([0.2, 0.1])),
        "raw0": _np("np.zeros(2)"), "a0": _np("np.zeros(2)"), "learning_rate": _v(0.1), "eta": _v(0.1),
        "penalty": _v(10.0), "project": _call("dpgcore.constraints", "__getattribute__", "project_reacher"),
        "raw_actions": _np("np.zeros((4, 2))"), "n_steps": _v(3)},
    "dpgcore.distributional.*": {
        "support": _np("np.linspace(-10.0, 10.0, 11)"), "atoms": _np("np.linspace(-5.0, 5.0, 4)"),
        "probs": _np("np.full(4, 0.25)"), "atoms_p": _np("np.linspace(-5.0, 5.0, 4)"), "probs_p": _np("np.full(4, 0.25)"),
        "atoms_q": _np("np.linspace(-4.0, 4.0, 4)"), "probs_q": _np("np.full(4, 0.25)"), "rewards": _np("np.ones(3)"),
        "spacing": _v(1.0), "seed": _v(0), "v_min": _v(-10.0), "v_max": _v(10.0), "n_atoms": _v(11), "n": _v(2),
        "V": _np("np.zeros(3)"), "state": _v(0)},
    "dpgcore.distributional.operators.*": {"probs": _np("np.full((3, 11), 1 / 11)")},
    "dpgcore.distributional.projection.categorical_mean": {"probs": _np("np.full(11, 1 / 11)")},
    **{f"dpgcore.pixels.{name}": {"mean": _v(0.3), "std": _v(1.2)}  # these take scalars (mu, sigma)
       for name in ("gauss_hermite_expectation", "gradient_estimator_variances", "pathwise_gradient_samples",
                    "score_function_samples")},
    "dpgcore.pixels.*": {
        "qpos": _np("np.array([0.0, 0.1])"), "frames": _np("np.zeros((2, 8, 8), dtype=np.uint8)"),
        "mean": _np("np.zeros(3)"), "log_var": _np("np.zeros(3)"), "std": _np("np.ones(3)"), "eps": _np("np.zeros(3)"),
        "x": _np("np.zeros(3)"), "sigma": _v(1.0), "f": _v(lambda z: z**2), "df": _v(lambda z: 2 * z)},
    "dpgcore.searchmimic.tree_cosine": {"a": _np("np.ones(3)"), "b": _np("np.ones(3)")},
    "dpgcore.searchmimic.*": {
        "eta": _v(0.1), "actor_params": _np("{'W': np.full((3, 2), 0.1)}"), "critic_params": _np("{'M': np.eye(3)[:, :2]}"),
        "actor_fn": _v(lambda p, o: o @ p["W"]), "critic_fn": _v(lambda p, o, a: -((a - o @ p["M"]) ** 2).sum(-1)),
        "obs": _np("np.linspace(-1.0, 1.0, 12).reshape(4, 3)"), "targets": _np("np.zeros((4, 2))"),
        "learning_rate": _v(0.1), "jacobians": _np("np.linspace(-1.0, 1.0, 24).reshape(4, 2, 3)"),
        "dqda": _np("np.ones((4, 2))")},
    "dpgcore.gradcheck.numerical_jacobian": {"f": _v(lambda x: __import__("numpy").asarray(x) ** 2)},
    "dpgcore.tabular.mdp.FiniteMDP": {
        "n_states": _v(3), "action_dim": _v(2), "gamma": _v(0.9), "mu0": _ex("mdp", lambda m: m.mu0),
        "reward": _ex("mdp", lambda m: m.reward), "transition": _ex("mdp", lambda m: m.transition)},
    "dpgcore.tabular.mdp.quadratic_softmax_mdp": {
        **{k: _ex("mdp", lambda m, k=k: m.params[k]) for k in ("base", "target", "curvature", "W", "z")},
        "mu0": _ex("mdp", lambda m: m.mu0)},
    "dpgcore.tabular.mdp.random_mdp": {"n_states": OMIT, "action_dim": OMIT},
    "dpgcore.tabular.gaussian.gauss_hermite": {"n_points": _v(4)},
    "dpgcore.tabular.gradient.tanh_linear_policy": {"features": _ex("features")},
    "dpgcore.tabular.actor_critic.actor_critic": {
        "config": lambda ex: __import__("dpgcore.tabular", fromlist=["x"]).ActorCriticConfig(n_steps=20, eval_every=10)},
    "dpgcore.tabular.actor_critic.compatible_critic": {"features": OMIT},
    "dpgcore.lqr.compatible.compatible_critic": {"features": _np("np.eye(2)")},
    "dpgcore.lqr.problem.LQR": {k: _ex("prob", lambda p, k=k: getattr(p, k)) for k in ("A", "B", "Q", "R", "Sigma0")},
    "dpgcore.lqr.problem.random_lqr": {"n": OMIT, "m": OMIT},
    "dpgcore.lqr.problem.action_value_gradient": {"x": _np("np.ones(2)")},
    "dpgcore.lqr.problem.action_value": {"x": _np("np.ones(2)")},
    "dpgcore.lqr.problem.lyapunov": {"gamma": _v(0.9)},
    "dpgcore.lqr.descent.descend": {"n_steps": _v(2), "K0": _ex("K", lambda K: 0.9 * K)},  # off the optimum
    "dpgcore.noise.autocorrelation": {"x": _ex("path")},
    "dpgcore.noise.displacement_variance": {"n_steps": _v(10)},
    "dpgcore.noise.adapt_param_noise": {"state": lambda ex: __import__("dpgcore.noise", fromlist=["x"]).ParamNoiseState(ex.jnp.asarray(0.1))},
    "dpgcore.noise.*.sample": {"n_steps": _v(5), "shape": _v((2,)), "x0": _np("np.zeros(2)")},
    "dpgcore.overestimation.noisy_q_iteration": {"gamma": _v(0.5), "n_iter": _v(30), "n_replicas": _v(8)},
    "dpgcore.overestimation.bias_recursion": {"n_iter": _v(5)},
    "dpgcore.overestimation.fourier_field": {"n_states": _v(3), "action_dim": _v(2)},
    "dpgcore.overestimation.phase_grid": {"n_points": _v(4)},
    "dpgcore.overestimation.expected_max": {"n": _v(3)},
    "dpgcore.distributional.nstep.nstep_value": {"V": _np("np.zeros(3)")},
    "dpgcore.distributional.nstep.nstep_categorical_targets": {  # (T, K): rewards (3,) and the support of
        "terminated": _np("np.zeros(3, dtype=bool)"), "truncated": _np("np.zeros(3, dtype=bool)"),  # distributional.*
        "next_probs": _np("np.full((3, 11), 1 / 11)")},
    "dpgcore.course.grading.grade": {"sandbox": _v(False), "workdir": OMIT},
    "dpgcore.course.build.build": {"out": _ex("out_dir")},
    "dpgcore.course.cluster.grade_on_cluster": {"tasks": _v([]), "scheduler": _v("tcp://127.0.0.1:9")},
    "dpgcore.course.submission.find_master": {"name": _v("00-tiny.ipynb")},
    "dpgcore.course.paths.*": {"given": _ex("masters")},
    "dpgcore.course.release.release_notebook": {"name": _v("00-tiny.ipynb")},
    "dpgcore.course.workspace.update": {"folder": _ex("out_dir")},
    "dpgcore.course.site.*": {"markdown": _v("| a | $|x|$ |\n<details><summary>Hint 1</summary>x</details>"),
                              "site": _ex("masters")},
    "dpgcore._cluster.*": {"address": _v("tcp://127.0.0.1:9")},
    "dpgcore.checks._base.*": {"fn": _v(lambda *args, **kwargs: 0.0), "quantity": _v("x"), "yours": _np("np.array([1.0, 2.1])"),
                               "rtol": _v(1e-6), "mistakes": _v([]), "message": _v("failed")},
    "dpgcore.checks.summary.summary": {"entries": _v([("0.1", 1, lambda: None)])},
    # dpgcore.rl's building blocks
    "dpgcore.rl.networks.mlp_init": {"sizes": _v([3, 8, 1])},
    "dpgcore.rl.networks.actor_apply*": {"action_scale": _np("np.ones(1)"), "action_offset": _np("np.zeros(1)")},
    "dpgcore.rl.networks.critic_apply": {
        "params": lambda ex: __import__("dpgcore.rl.networks", fromlist=["x"]).critic_init(ex.key, 3, 1, (8,), 2)},
    "dpgcore.rl.networks.*": {"params": _ex("params")},
    "dpgcore.rl.replay.replay_add": {"obs": _np("np.ones(3)"), "action": _np("np.zeros(1)"), "reward": _v(1.0),
                                     "next_obs": _np("np.ones(3)"), "terminated": _v(False), "truncated": _v(False)},
    "dpgcore.rl.replay.replay_sample": {"shape": _v((4,))},
    "dpgcore.rl.per.SumTree*": {"idx": _np("np.array([0, 1])"), "values": _np("np.array([1.0, 2.0])"),
                                "u": _np("np.array([0.5])")},
    "dpgcore.rl.per.PrioritizedSampler*": {"idx": _np("np.array([0, 1])"), "td_errors": _np("np.array([0.5, -0.2])"),
                                           "shape": _v((4,)), "beta": _v(0.4)},
    "dpgcore.rl.per.beta_schedule": {"step": _v(10), "total_steps": _v(100), "beta0": _v(0.4)},
    "dpgcore.rl.per.importance_weights": {"probs": _np("np.array([0.25, 0.75])"), "n_items": _v(2), "beta": _v(0.5)},
    "dpgcore.rl.per.weighted_td_fixed_point": {"rewards": _np("np.ones(3)"), "sample_weights": _np("np.full(3, 1 / 3)")},
    "dpgcore.rl.nstep.nstep_batch": {"idx": _np("np.array([0, 1, 2])")},
    "dpgcore.rl.nstep.nstep_targets": {"rewards": _np("np.ones(4)"), "next_values": _np("np.zeros(4)")},
    "dpgcore.rl.envs.*": {"env": lambda ex: ex.make_pendulum_env(), "state": _np("np.zeros(4)")},  # its own: states are set
    "dpgcore.rl.constraints_env.ProjectActions*": {"env": _ex("reacher_env"), "action": _np("np.zeros(2)")},
    "dpgcore.rl.pixel_envs.PixelObservation*": {"env": _ex("pendulum_env"), "qpos": _np("np.array([0.0, 0.1])"),
                                                "observation": _np("np.zeros(4)")},
    "dpgcore.rl.pixel_envs.ObservationSpec": {"kind": _v("pixels")},
    "dpgcore.rl.pixel_envs.collect_frames": {"n_frames": _v(4), "seed": _v(0)},
    "dpgcore.rl.pixel_envs.make_observation_spec": {"obs": _v("pixels")},
    "dpgcore.rl.vae.*": {
        "params": lambda ex: __import__("dpgcore.rl.vae", fromlist=["x"]).vae_init(ex.key, 9, 2, hidden=4),
        "x": _np("np.zeros((2, 9))"), "z": _np("np.zeros((2, 2))"), "eps": _np("np.zeros((2, 2))"), "obs_sigma": _v(0.1),
        "image_size": _v(9), "latent_dim": _v(2), "frames": _np("np.zeros((4, 3, 3), dtype=np.uint8)"), "steps": _v(2),
        "seed": _v(0), "train_features": _np("np.array([[0.0, 1], [1, 0], [1, 1], [2, 1], [0, 2], [3, 1]])"),
        "train_targets": _np("np.arange(6.0)[:, None]"), "test_features": _np("np.array([[1.0, 2], [2, 2], [3, 0]])"),
        "test_targets": _np("np.array([[0.0], [1], [2]])")},
    "dpgcore.rl.values.monte_carlo_returns": {
        "actor_np": _ex("pendulum_state", lambda s: __import__("dpgcore.rl.networks", fromlist=["x"]).host_params(s.actor)),
        "action_scale": _np("np.full(1, 3.0)"), "action_offset": _np("np.zeros(1)"), "sim_states": _np("np.zeros((2, 4))")},
    "dpgcore.rl.values.value_estimates": {"state": _ex("pendulum_state"), "buffer": _ex("pendulum_buf")},
    "dpgcore.rl.lab.*": {
        "records": _v([_RECORD]), "runs": _v({"DDPG": [_RECORD], "TD3": [_RECORD]}), "name": _v("DDPG"), "baseline": _v("DDPG"),
        "record_a": _v(_RECORD), "record_b": _v(_RECORD), "name_a": _v("a"), "name_b": _v("b"),
        "ax": lambda ex: __import__("matplotlib.figure", fromlist=["x"]).Figure().add_subplot(),
        "result": _ex("reacher_result")},
    "dpgcore.checks.rl.pixel_envs.encode_observation": {"vae_params": lambda ex: __import__("dpgcore.rl.vae", fromlist=["x"]).vae_init(
        ex.key, __import__("dpgcore.pixels", fromlist=["x"]).HEIGHT * __import__("dpgcore.pixels", fromlist=["x"]).WIDTH, 2, hidden=8)},
}


def good_for(qual: str, pname: str, required: bool = True):
    """The baseline thunk of one parameter: the function's own table, then (for a parameter without a default)
    the name's, else None (the default)."""
    for pattern, table in GOOD_BY_FUNCTION.items():
        if fnmatch.fnmatchcase(qual, pattern) and pname in table:
            return table[pname]
    return GOOD_BY_NAME.get(pname) if required else None

# The dpg-course subcommands: a valid command line for each, as {option or positional dest: value (None: a flag)}.
GOOD_CLI = {
    "release": lambda ex: {"--masters": str(ex.masters), "--out": str(ex.out_dir), "--check": None},
    "workspace": lambda ex: {"--dir": str(ex.out_dir), "--released": str(ex.released)},
    "check": lambda ex: {"notebooks": str(ex.notebook_file), "--timeout": "300"},
    "grade": lambda ex: {"submissions": str(ex.submissions), "--masters": str(ex.masters), "--no-sandbox": None,
                         "--csv": str(ex.tmp / "g.csv"), "--gradebook": str(ex.tmp / "gb.csv"),
                         "--feedback": str(ex.out_dir)},
    "course": lambda ex: {"--masters": str(ex.masters), "--out": str(ex.out_dir)},
    "site": lambda ex: {"--out": str(ex.out_dir), "--masters": str(ex.masters)},
    # --out cannot be written: a case that is not refused by its own check is refused there, before any training
    "train": lambda ex: {"--steps": "100", "--out": str(ex.a_file / "sub" / "run.json")},
}
CLI_BAD = {  # options whose bad values are not their type's
    "--seed": [("neg", "-1"), ("float", "1.5"), ("str", "a"), ("huge", str(2**64))],
    "--threshold": [("nan", "nan"), ("inf", "inf"), ("str", "a")],
    "--jobs": [("zero", "0"), ("neg", "-1"), ("float", "1.5"), ("str", "a")],
}
CLI_PATHS_IN = {"masters", "released", "submissions", "notebooks"}
CLI_PATHS_OUT = {"out", "dir", "csv", "gradebook", "feedback", "workdir"}

# The DPGCORE_* settings: the variable each reading function parses, and values it must refuse.
ENV_CASES = {
    "dpgcore.settings.scale": ("DPGCORE_SCALE", ["nan", "inf", "-1", "0", "a", ""]),
    "dpgcore.settings.workers": ("DPGCORE_WORKERS", ["0", "-1", "1.5", "a", ""]),
    "dpgcore.settings.xla_threads": ("DPGCORE_XLA_THREADS", ["0", "-1", "1.5", "a", ""]),
    "dpgcore.settings.grader_seed": ("DPGCORE_GRADER_SEED", ["-1", "1.5", "a", "", str(2**63)]),
}


# ---------------------------------------------------------------------------------------------- the worker


class CaseTimeout(BaseException):
    """Raised by SIGALRM in a case that runs past its limit (a BaseException: ``except Exception`` lets it through)."""


def names(message: str, pname: str) -> bool:
    """Does ``message`` name the parameter (as a word; ``--opt`` and ``$VAR`` literally)?"""
    if pname.startswith("$"):
        return pname[1:] in message
    if pname.startswith("--"):
        return pname in message
    return re.search(rf"(?<![\w]){re.escape(pname)}(?![\w])", message) is not None


def _finite(value, depth: int = 0) -> bool:
    import numpy as np

    if depth > 6:
        return True
    if isinstance(value, dict):
        return all(_finite(v, depth + 1) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite(v, depth + 1) for v in value)
    if isinstance(value, (bool, str, bytes)) or value is None:
        return True
    if isinstance(value, (int, float)) or (hasattr(value, "dtype") and getattr(value.dtype, "kind", "") in "fc"):
        try:
            return bool(np.all(np.isfinite(np.asarray(value))))
        except TypeError:
            return True
    return True


def _describe(value) -> str:
    text = repr(value).replace("\n", " ")
    return f"returned {type(value).__name__} {text[:100]}"


def _judge(err: BaseException, pname: str) -> tuple[str, str]:
    message = str(err).strip()
    detail = f"{type(err).__name__}: {message[:300]}"
    if "\n" in message:
        return "multiline", detail
    if not message or not names(message, pname):
        return "unclear", detail
    return "ok", ""


class Worker:
    def __init__(self, group: str, resume: str | None, proto):
        self.group, self.resume, self.proto = group, resume, proto
        self.counts = {"functions": 0, "records": 0, "cases": 0, "not_walked": 0}
        self.timeouts: dict[str, int] = {}
        self.target = ""
        self.start = time.perf_counter()

    def emit(self, **msg):
        self.proto.write(json.dumps(msg) + "\n")
        self.proto.flush()

    def skip(self, case: str) -> bool:
        if self.resume is None:
            return False
        if case == self.resume:
            self.resume = None
        return True

    def run(self, case: str, pname: str, call, expect: str = "refuse", assertion_ok: bool = False) -> None:
        if self.skip(case):
            return
        self.counts["cases"] += 1
        if self.timeouts.get(self.target, 0) >= TIMEOUTS_PER_FUNCTION:
            self.emit(case=case, outcome="skipped", detail=f"{TIMEOUTS_PER_FUNCTION} earlier cases of this function timed out")
            return
        self.emit(start=case)
        try:
            call = call()  # the baselines, built before the clock starts (a first MDP compiles)
        except Exception as err:  # noqa: BLE001
            self.emit(case=case, outcome="no-baseline", detail=f"building the valid arguments failed: {type(err).__name__}: {str(err)[:200]}")
            return
        # an input accepted on purpose, or one whose answer is checked, does the work: the longer limit
        deliberate = any(fnmatch.fnmatchcase(case, p) for p in DELIBERATE)
        limit = CASE_SECONDS if expect == "refuse" and not deliberate else 8 * CASE_SECONDS
        signal.setitimer(signal.ITIMER_REAL, limit)
        try:
            result = call()
            signal.setitimer(signal.ITIMER_REAL, 0)
            outcome = ("ok", "") if expect == "finite" and _finite(result) else (
                "nonfinite" if expect == "finite" else "accepted", _describe(result))
        except CaseTimeout:
            outcome = ("timeout", f"still running after {limit:g} s")
        except MemoryError:
            outcome = ("memory", "MemoryError under the worker's address-space limit")
        except (ValueError, TypeError) as err:
            outcome = _judge(err, pname)
        except AssertionError as err:
            outcome = (_judge(err, "Exercise") if assertion_ok else ("other-error", f"AssertionError: {str(err)[:300]}"))
        except SystemExit as err:
            outcome = ("other-error", f"SystemExit({err.code})")
        except Exception as err:  # noqa: BLE001
            outcome = ("other-error", f"{type(err).__name__}: {str(err).strip()[:300]}")
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        if outcome[0] == "timeout" and not deliberate:
            self.timeouts[self.target] = self.timeouts.get(self.target, 0) + 1
        self.emit(case=case, outcome=outcome[0], detail=" ".join(outcome[1].split()))

    # ------------------------------------------------------------------ functions and classes

    def targets(self, modules: list[str]):
        import importlib
        import inspect

        public = set(public_modules())
        seen = set()
        for modname in modules:
            if modname == "cli":
                continue
            try:
                mod = importlib.import_module(modname)
            except Exception as err:  # noqa: BLE001
                yield f"{modname}", None, f"import failed: {type(err).__name__}: {err}"
                continue
            for name in getattr(mod, "__all__", []):
                obj = getattr(mod, name, None)
                if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                    continue
                home = getattr(obj, "__module__", modname)
                if home != modname and home in public:
                    continue  # walked where it is defined
                qual = f"{home}.{obj.__qualname__}"
                if qual in seen:
                    continue
                seen.add(qual)
                if inspect.isclass(obj) and (issubclass(obj, tuple) or issubclass(obj, BaseException)):
                    self.emit(record=qual)
                    continue
                yield qual, obj, None
                if inspect.isclass(obj):
                    for mname, member in vars(obj).items():
                        if not mname.startswith("_") and inspect.isfunction(member):
                            yield f"{qual}.{mname}", (obj, mname), None

    def walk_callable(self, qual: str, obj, ex: Examples, instances: dict) -> None:
        import inspect

        method = isinstance(obj, tuple)
        fn = getattr(obj[0], obj[1]) if method else obj
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            return
        params = [p for p in sig.parameters.values() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        if method:
            params = params[1:]  # self
        if any(fnmatch.fnmatchcase(f"{qual}:*", pattern) for pattern in NOT_WALKED if pattern.endswith(":*")):
            return
        base, missing = {}, []
        for p in params:
            thunk = good_for(qual, p.name, p.default is p.empty)
            if thunk is OMIT or (thunk is None and p.default is not p.empty):
                continue
            if thunk is None:
                missing.append(p.name)
            else:
                base[p.name] = thunk
        self.emit(target=qual)
        self.target = qual
        self.counts["functions"] += 1
        if missing:
            case = f"{qual}:{','.join(missing)}:no-baseline"
            if not self.skip(case):
                self.counts["cases"] += 1
                self.emit(case=case, outcome="no-baseline", detail=f"add {', '.join(missing)} to GOOD_BY_NAME or GOOD_BY_FUNCTION")
            return

        def instance():
            cls = obj[0]
            if cls not in instances:
                instances[cls] = cls(**self.arguments(f"{cls.__module__}.{cls.__qualname__}", cls, ex))
            return instances[cls]

        for p in params:
            if any(fnmatch.fnmatchcase(f"{qual}:{p.name}", pattern) for pattern in NOT_WALKED):
                continue
            try:
                example = base[p.name](ex) if p.name in base else p.default
            except Exception:  # noqa: BLE001 - reported by the case
                example = None
            optional = p.default is None or "None" in str(p.annotation)
            kind = kind_of(qual, p.name, str(p.annotation).replace("'", ""), example)
            extra = [(label, make(ex), "refuse") for label, make in EXTRA_BAD.get(f"{qual}:{p.name}", [])]
            for label, value, expect in bad_values(kind, optional, example, ex) + extra:
                def call(p=p, value=value):
                    target = getattr(instance(), obj[1]) if method else fn
                    args, kwargs = [], {}
                    for q in params:
                        if q.name == p.name:
                            v = value
                        elif q.name in base:
                            v = base[q.name](ex)
                        else:
                            continue
                        if q.kind == q.POSITIONAL_ONLY:
                            args.append(v)
                        else:
                            kwargs[q.name] = v
                    return lambda: target(*args, **kwargs)

                self.run(f"{qual}:{p.name}:{label}", p.name, call, expect,
                         assertion_ok=qual.startswith("dpgcore.checks.") and p.name == "student_fn")

    def arguments(self, qual: str, fn, ex: Examples) -> dict:
        import inspect

        out = {}
        for p in inspect.signature(fn).parameters.values():
            thunk = good_for(qual, p.name, p.default is p.empty)
            if thunk is OMIT or (thunk is None and p.default is not p.empty) or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            out[p.name] = thunk(ex)
        return out

    # ------------------------------------------------------------------ the command line and the settings

    def walk_cli(self, ex: Examples) -> None:
        import argparse
        import contextlib
        import io

        from dpgcore.course import cli

        parser = cli.build_parser()
        subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for name, sub in subs.choices.items():
            qual = f"cli {name}"
            self.target = qual
            self.emit(target=qual)
            self.counts["functions"] += 1
            if name not in GOOD_CLI:
                case = f"{qual}:*:no-baseline"
                if not self.skip(case):
                    self.emit(case=case, outcome="no-baseline", detail="add the subcommand to GOOD_CLI")
                continue
            for action in sub._actions:
                if action.nargs == 0 or isinstance(action, argparse._HelpAction):
                    continue
                opt = action.option_strings[-1] if action.option_strings else action.dest
                for label, value in _cli_bad(action, ex):
                    def call(opt=opt, value=value):
                        given = GOOD_CLI[name](ex)
                        given[opt] = value
                        argv = [name] + [v for k, v in given.items() if not k.startswith("--")]
                        for k, v in given.items():
                            if k.startswith("--"):
                                argv += [k] if v is None else [k, v]

                        def run():
                            err, out = io.StringIO(), io.StringIO()
                            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                                try:
                                    code = cli.main(argv)
                                except SystemExit as stop:
                                    code = stop.code
                            text = err.getvalue().strip()
                            if code != 2:
                                return f"exit {code}: {text[-200:]}"
                            raise ValueError(text)  # judged like any other refusal: one line, naming the option

                        return run

                    self.run(f"{qual}:{opt}:{label}", opt, call)

    def walk_env(self) -> None:
        import importlib

        for qual, (var, values) in ENV_CASES.items():
            module, name = qual.rsplit(".", 1)
            fn = getattr(importlib.import_module(module), name)
            for value in values:
                def call(value=value, var=var, fn=fn):
                    def run():
                        old = os.environ.get(var)
                        os.environ[var] = value
                        try:
                            return fn()
                        finally:
                            os.environ.pop(var) if old is None else os.environ.__setitem__(var, old)

                    return run

                self.run(f"{qual}:${var}:{value or 'empty'}", f"${var}", call)


def _cli_bad(action, ex: Examples) -> list[tuple[str, str]]:
    opt = action.option_strings[-1] if action.option_strings else action.dest
    if opt in CLI_BAD:
        return CLI_BAD[opt]
    if action.choices:
        return [("unknown", "nope")]
    if action.type is int:
        return [("zero", "0"), ("neg", "-1"), ("float", "1.5"), ("str", "a"), ("huge", "1000000000000")]
    if action.type is float:
        return [("nan", "nan"), ("inf", "inf"), ("neg", "-1"), ("zero", "0"), ("str", "a")]
    if opt in CLI_BAD:
        return CLI_BAD[opt]
    if action.dest in CLI_PATHS_IN:
        return [("missing", str(ex.tmp / "missing" / "x"))]
    if action.dest in CLI_PATHS_OUT:
        return [("under-file", str(ex.a_file / "sub"))]
    return [("unknown", "nope")]


def main(argv: list[str]) -> int:
    import argparse
    import shutil
    import tempfile

    parser = argparse.ArgumentParser()
    parser.add_argument("--child")
    parser.add_argument("--resume")
    parser.add_argument("--tmp", help="the worker's scratch folder (made by the parent)")
    parser.add_argument("--pending", action="store_true")
    parser.add_argument("--write", action="store_true", help="with --pending: write the table into this file")
    parser.add_argument("--walk", nargs="*", help="walk these groups (all if none) and print what fails")
    args = parser.parse_args(argv)
    if args.pending:
        return print_pending()
    if args.walk is not None:
        outcomes, counts, seconds = run_walk(args.walk or None)
        failing, stale, tally = summarise(outcomes, counts)
        print(*failing, *stale, sep="\n")
        print(summary_line(counts, tally, failing, seconds))
        return 0
    proto = os.fdopen(os.dup(1), "w", buffering=1)  # the protocol; the library's own prints go nowhere
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    sys.stdout = open(os.devnull, "w")
    signal.signal(signal.SIGALRM, _alarm)
    tmp = Path(args.tmp) if args.tmp else Path(tempfile.mkdtemp(prefix="dpg-surface-"))
    os.chdir(tmp)  # a command's default outputs (grades.csv, runs/) land here
    worker = Worker(args.child, args.resume, proto)
    modules = groups()[args.child]
    ex = Examples(tmp)
    try:
        for qual, obj, error in worker.targets(modules):
            if obj is None:
                worker.run(f"{qual}:import:error", "import", lambda: (lambda: (_ for _ in ()).throw(ImportError(error))))
                continue
            if worker.counts["functions"] == 0:
                _limit_memory()
            instances: dict = {}
            worker.walk_callable(qual, obj, ex, instances)
        if "cli" in modules:
            worker.walk_cli(ex)
        if any(m == "dpgcore.settings" for m in modules):
            worker.walk_env()
    finally:
        worker.emit(seconds=round(time.perf_counter() - worker.start, 1))
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _alarm(signum, frame):
    raise CaseTimeout()


def _limit_memory() -> None:
    import resource

    size = 0
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                size = int(line.split()[1]) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (size + MEMORY_HEADROOM, resource.getrlimit(resource.RLIMIT_AS)[1]))


OWNED = ("dpgcore.gradcheck", "dpgcore.tabular", "dpgcore.lqr", "dpgcore.overestimation", "dpgcore.noise",
         "dpgcore.settings", "dpgcore.course", "cli")


def print_pending() -> int:
    """Walk everything and print the PENDING table of today's failures outside the owned modules."""
    outcomes, counts, seconds = run_walk()
    table: dict[str, list[str]] = {}
    owned = []
    for case, (outcome, detail) in sorted(outcomes.items()):
        if outcome == "ok" or any(fnmatch.fnmatchcase(case, p) for p in DELIBERATE):
            continue
        qual, param, label = case.rsplit(":", 2)
        if f"{qual}:{param}" in PENDING_THROUGH:
            continue
        if qual.startswith(OWNED) and not _outside(qual):
            owned.append(f"{case}: {outcome}: {detail}")
        else:
            table.setdefault(f"{qual}:{param}", []).append(label)
    block = "".join(f"    {key!r}: {' '.join(labels)!r},\n" for key, labels in table.items())
    if "--write" in sys.argv:  # put the table into this file, between its markers
        text = Path(__file__).read_text()
        start, end = text.index("# BEGIN PENDING\n") + len("# BEGIN PENDING\n"), text.index("# END PENDING")
        Path(__file__).write_text(text[:start] + block + text[end:])
    print("PENDING = {\n" + block + "}")
    print(f"# {len(owned)} failing in the owned modules:", *owned, sep="\n# ")
    print(f"# {seconds:.1f} s")
    return 0


if __name__ == "__main__":  # python tests/test_surface.py --child GROUP [--resume CASE] | --pending
    sys.exit(main(sys.argv[1:]))
