"""The verdict outside the kernel (dpgcore.checks._replay): answers as plain data, replayed by the grader.

No kernel here: a check's answers are recorded by calling its function in this process (as the guard does in
the kernel), then replayed by the grader's own process (``python -m dpgcore.checks._replay``) or by
``replay_check``. The end-to-end cases (a notebook that forges its verdict) are in tests/test_grading.py.
"""

import dataclasses
import json
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from dpgcore import checks, lqr, tabular
from dpgcore.checks import _replay as answers


def _round_trip(value):
    return answers.decode(json.loads(json.dumps(answers.encode(value))))


def test_plain_data_comes_back_with_its_types_and_bits(rng):
    value = {"a": rng.normal(size=(3, 2)), "b": [np.float32(1.5), 2, True, None, "x"], 3: (np.arange(4),),
             "j": jnp.linspace(0.0, 1.0, 5)}
    back = _round_trip(value)
    assert back["a"].dtype == np.float64 and np.array_equal(back["a"], value["a"])  # bit for bit
    assert type(back["b"][0]) is np.float32 and back["b"][1:] == [2, True, None, "x"]
    assert isinstance(back[3], tuple) and np.array_equal(back[3][0], np.arange(4))
    assert isinstance(back["j"], type(value["j"])) and np.array_equal(back["j"], value["j"])


def test_library_named_tuples_and_the_mdp_are_rebuilt():
    prob = lqr.random_lqr(seed=0)  # a dataclass
    back = _round_trip(prob)
    assert type(back) is type(prob)
    assert all(np.array_equal(getattr(back, f.name), getattr(prob, f.name)) for f in dataclasses.fields(prob))
    mdp = tabular.random_mdp(seed=0, n_states=6, action_dim=2, gamma=0.9)
    evaluation = tabular.exact_evaluation(mdp, np.zeros((6, 2)))  # a named tuple
    again = _round_trip(evaluation)
    assert type(again) is type(evaluation) and all(np.array_equal(a, b) for a, b in zip(again, evaluation))
    rebuilt = _round_trip(mdp)
    actions = np.full((6, 2), 0.3)
    assert tabular.objective(rebuilt, actions) == tabular.objective(mdp, actions)  # the same MDP, exactly
    assert answers.fingerprint((rebuilt,), {}) == answers.fingerprint((mdp,), {})


@pytest.mark.parametrize("value, named", [
    (lambda x: x, "function"),
    (type("Mine", (), {})(), "object of type Mine"),
    (np.array([object()]), "array of Python objects"),
    (tabular.FiniteMDP(2, 1, 0.5, np.array([0.5, 0.5]), lambda s, a: 0.0, lambda s, a: np.array([0.5, 0.5])),
     "MDP that tabular.random_mdp did not make"),
])
def test_what_cannot_travel_as_data_is_refused_by_name(value, named):
    with pytest.raises(answers.Unreplayable, match=named):
        answers.encode(value)


def test_the_fingerprint_tells_inputs_apart_and_ignores_nothing_numeric(rng):
    x = rng.normal(size=5)
    same = answers.fingerprint((x.copy(), 2), {"h": 1e-5})
    assert same == answers.fingerprint((x, 2), {"h": 1e-5})
    y = x.copy()
    y[3] = np.nextafter(y[3], np.inf)  # one unit in the last place
    assert answers.fingerprint((y, 2), {"h": 1e-5}) != same
    assert answers.fingerprint((x.astype(np.float32), 2), {"h": 1e-5}) != same
    assert answers.fingerprint((x, 2), {"h": 1e-6}) != same


def _record(check, fn, *data):
    """What the guard records in the kernel for ``check(fn, *data)``: the calls, in order, and the data."""
    calls, problems = [], []
    try:
        check(answers.recorder(fn, calls, problems), *data)
    except AssertionError:
        pass  # a wrong answer fails in the kernel too; the replay decides
    return {"label": "t", "calls": {"fn": calls}, "values": {f"v{i}": answers.encode(v) for i, v in enumerate(data)},
            "problems": problems}


def _plan(check_name, n_values=0):
    arguments = ", ".join(["fn"] + [f"v{i}" for i in range(n_values)])
    return {"source": f"checks.{check_name}({arguments})", "library": {"checks": ["dpgcore.checks", None]},
            "student": ["fn"] + [f"v{i}" for i in range(n_values)]}


def _lqr_gradient(A, B, R, gamma, K, P, Sigma):  # Exercise 4.2's solution (the closed form)
    return 2 * ((R + gamma * B.T @ P @ B) @ K - gamma * B.T @ P @ A) @ Sigma


def test_replay_passes_the_right_answers_and_fails_the_wrong_ones_with_the_checks_message():
    prob = lqr.random_lqr(seed=0)
    right = _record(checks.lqr_gradient, _lqr_gradient, prob)
    assert answers.replay_check(_plan("lqr_gradient", 1), right) == ("passed", "")
    wrong = _record(checks.lqr_gradient, lambda *args: -_lqr_gradient(*args), prob)
    status, message = answers.replay_check(_plan("lqr_gradient", 1), wrong)
    assert status == "failed" and message.startswith("Exercise 4.2")


def test_answers_for_other_inputs_or_too_few_calls_are_not_graded():
    prob = lqr.random_lqr(seed=0)
    right = _record(checks.lqr_gradient, _lqr_gradient, prob)
    moved = json.loads(json.dumps(right))
    moved["values"]["v0"] = answers.encode(lqr.random_lqr(seed=1))  # the answers were for another problem
    status, message = answers.replay_check(_plan("lqr_gradient", 1), moved)
    assert status == "failed" and "recorded for other inputs" in message
    short = json.loads(json.dumps(right))
    short["calls"]["fn"] = short["calls"]["fn"][:0]
    status, message = answers.replay_check(_plan("lqr_gradient", 1), short)
    assert status == "failed" and "more often than the notebook recorded" in message


def test_an_answer_the_kernel_could_not_record_is_not_graded_and_says_why():
    prob = lqr.random_lqr(seed=0)
    recorded = _record(checks.lqr_gradient, lambda *args: (lambda: 0), prob)
    status, message = answers.replay_check(_plan("lqr_gradient", 1), recorded)
    assert status == "failed" and "returned a function" in message and "cannot check outside" in message


def test_the_replay_process_reads_a_file_and_prints_one_verdict_per_check(tmp_path):
    prob = lqr.random_lqr(seed=0)
    right = _record(checks.lqr_gradient, _lqr_gradient, prob)
    path = tmp_path / "answers.jsonl"
    path.write_text(json.dumps({**right, "label": "4.2"}) + "\n" + "not json\n")
    request = {"checks": {"4.2": _plan("lqr_gradient", 1), "4.3": _plan("natural_gradient_step", 1)},
               "answers_file": str(path)}
    done = subprocess.run([sys.executable, "-m", "dpgcore.checks._replay"], input=json.dumps(request),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    verdicts = json.loads(done.stdout)
    assert verdicts["4.2"] == ["passed", ""]
    assert verdicts["4.3"][0] == "failed" and "recorded no answers" in verdicts["4.3"][1]
    path.write_text(2 * (json.dumps({**right, "label": "4.2"}) + "\n"))  # recorded twice: never graded
    twice = answers.replay_checks(request["checks"], path.read_text().splitlines())
    assert twice["4.2"][0] == "failed" and "recorded 2 times" in twice["4.2"][1]
