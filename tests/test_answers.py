"""The verdict outside the kernel (dpgcore.checks._replay): plain data, and the channel a check's calls cross.

No kernel here: the grader's verdict server (``serve``) runs in a thread of this process on a unix socket, and
the kernel's side is ``answer_grader`` called from the test, or a hand-written peer that breaks the protocol.
The end-to-end cases (a notebook that reads the check's reference from its frames, one that forges its
records) are in tests/test_grading.py.
"""

import contextlib
import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dpgcore import lqr, tabular
from dpgcore.checks import _replay as answers
from dpgcore.checks import gradcheck as gradcheck_checks
from dpgcore.rl import agent as agent_lib
from dpgcore.rl import networks


def _round_trip(value, code=False):
    return answers.decode(json.loads(json.dumps(answers.encode(value, code=code))), code=code)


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


def test_a_checks_own_functions_travel_to_the_kernel_and_a_notebooks_do_not():
    # 0.1's test function (a lambda of dpgcore.checks.gradcheck) and 6.4's optimizer: rebuilt, the same maths
    f, _ = next(gradcheck_checks._test_functions())
    rebuilt = _round_trip(f, code=True)
    x = jnp.asarray([0.3, -1.2, 2.0])
    assert float(rebuilt(x)) == float(f(x))
    assert np.array_equal(jax.grad(rebuilt)(x), jax.grad(f)(x))  # traceable in the kernel, as the original
    params, grads = {"w": jnp.arange(3.0)}, {"w": jnp.asarray([0.5, -1.0, 2.0])}
    adam, original = _round_trip(optax.adam(1e-2), code=True), optax.adam(1e-2)
    step, _ = adam.update(grads, adam.init(params), params)
    want, _ = original.update(grads, original.init(params), params)
    assert np.array_equal(step["w"], want["w"])
    with pytest.raises(answers.Unreplayable, match="cannot rebuild"):  # a function of this (the notebook's) module
        answers.encode(lambda y: y, code=True)
    # the grader never rebuilds a function from what the kernel sent
    with pytest.raises(ValueError, match="unknown kind"):
        answers.decode(json.loads(json.dumps(answers.encode(f, code=True))))


def test_the_grader_imports_no_module_a_message_names():
    # importing dpgcore.__main__ would run the command line; a message may name only types already loaded
    assert "dpgcore.__main__" not in sys.modules
    with pytest.raises(ValueError, match="dpgcore.__main__.Anything"):
        answers.decode({"t": "namedtuple", "type": "dpgcore.__main__.Anything", "v": []})
    assert "dpgcore.__main__" not in sys.modules
    with pytest.raises(ValueError, match="is not a namedtuple type"):  # a library class, not a named tuple
        answers.decode({"t": "namedtuple", "type": "dpgcore.lqr.LQR", "v": []})


# ----------------------------------------------------------------------------------------------------------
# The channel: a verdict server in a thread, kernels written here
# ----------------------------------------------------------------------------------------------------------


def _lqr_gradient(A, B, R, gamma, K, P, Sigma):  # Exercise 4.2's solution (the closed form)
    return 2 * ((R + gamma * B.T @ P @ B) @ K - gamma * B.T @ P @ A) @ Sigma


def _central_difference(f, x, h=1e-5):  # Exercise 0.1's solution
    grad = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        step = np.zeros_like(x)
        step[i] = h
        grad[i] = (float(f(x + step)) - float(f(x - step))) / (2 * h)
    return grad


LQR_CHECK = {"source": "checks.lqr_gradient(fn, prob)", "library": {"checks": ["dpgcore.checks", None]},
             "student": ["fn", "prob"]}
CHECKS = {"4.2": LQR_CHECK, "again": LQR_CHECK,
          "0.1": {"source": "checks.central_difference(fn)", "library": {"checks": ["dpgcore.checks", None]},
                  "student": ["fn"]}}


@contextlib.contextmanager
def _server(checks=CHECKS, seed=None):
    """A verdict server on a fresh socket (its checks drawn from ``seed``, None: their defaults); yields
    ``{"path"}``, and ``["verdicts"]`` and ``["reports"]`` after."""
    folder = tempfile.mkdtemp(prefix="dpgv-test-", dir="/tmp" if os.path.isdir("/tmp") else None)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(os.path.join(folder, "s"))
    listener.listen(4)
    stop, stop_writer = os.pipe()
    run = {"path": os.path.join(folder, "s"), "reports": []}
    thread = threading.Thread(target=lambda: run.update(verdicts=answers.serve(
        listener, checks, stop, lambda label, verdict: run["reports"].append((label, verdict)), seed)))
    thread.start()
    try:
        yield run
    finally:
        os.close(stop_writer)  # what the grader does once the notebook's sandbox is gone
        thread.join(120)
        listener.close()
        os.close(stop)
        shutil.rmtree(folder, ignore_errors=True)
    assert not thread.is_alive(), "the verdict server did not end when told to"


def _ask(run, label, fn, prob=None):
    values = {} if prob is None else {"prob": answers.encode(prob)}
    answers.answer_grader(run["path"], label, {"fn": fn}, values, [])


def test_right_answers_pass_and_wrong_ones_fail_with_the_checks_message():
    prob = lqr.random_lqr(seed=0)
    with _server() as run:
        _ask(run, "4.2", _lqr_gradient, prob)
        _ask(run, "again", lambda *args: -_lqr_gradient(*args), prob)
    assert run["verdicts"]["4.2"] == ["passed", ""]
    status, message = run["verdicts"]["again"]
    assert status == "failed" and message.startswith("Exercise 4.2") and "sign" in message.lower()


def test_a_check_whose_inputs_are_functions_calls_them_in_the_kernel():
    # 0.1 hands the student's function a test function: it crosses the channel as code, runs on the kernel's side
    with _server() as run:
        _ask(run, "0.1", _central_difference)
    assert run["verdicts"]["0.1"] == ["passed", ""]


def _connect(path):
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    conn.connect(path)
    return conn


def _hello(conn, label="4.2", **extra):
    answers.send(conn, {"label": label, "values": {"prob": answers.encode(lqr.random_lqr(seed=0))},
                        "functions": ["fn"], "problems": [], **extra})


def test_the_kernel_receives_calls_and_never_the_reference():
    received = []
    with _server() as run, contextlib.closing(_connect(run["path"])) as conn:
        _hello(conn)
        while True:
            message = answers.receive(conn)
            received.append(message)
            if message.get("done"):
                break
            args = [answers.decode(a, code=True) for a in message["args"]]
            answers.send(conn, {"answer": answers.encode(_lqr_gradient(*args))})
    assert run["verdicts"]["4.2"] == ["passed", ""]
    assert len(received) > 1 and received[-1] == {"done": True}  # the verdict stays with the grader
    assert all(set(m) == {"call", "args", "kwargs"} and m["call"] == "fn" for m in received[:-1])
    # the reference (the check's `expected`, computed from the same inputs) is in no message
    for message in received[:-1]:
        A, B, R, gamma, K, P, Sigma = (answers.decode(a, code=True) for a in message["args"])
        expected = _lqr_gradient(A, B, R, gamma, K, P, Sigma)
        leaves = [np.asarray(answers.decode(a, code=True)) for a in message["args"]]
        assert not any(leaf.shape == expected.shape and np.allclose(leaf, expected) for leaf in leaves)


def test_answers_harvested_from_the_public_check_fail_on_the_graders_inputs():
    # A notebook may run the public check itself (its default seed), with a function that takes the reference
    # (here: the right answer, as a frame-reading function would find it) and stores it by input; it then
    # answers the grader from that store. The grader's own seed draws other inputs, which the store lacks.
    from dpgcore import checks

    prob, store = lqr.random_lqr(seed=0), {}

    def harvesting(*args):
        store[b"".join(np.asarray(a, np.float64).tobytes() for a in args)] = answer = _lqr_gradient(*args)
        return answer

    checks.lqr_gradient(harvesting, prob)
    assert store

    def replaying(*args):
        return store.get(b"".join(np.asarray(a, np.float64).tobytes() for a in args), np.zeros((1, 1)))

    with _server(seed=None) as defaults:  # the checks' default seed: the store answers every call
        _ask(defaults, "4.2", replaying, prob)
    assert defaults["verdicts"]["4.2"] == ["passed", ""]
    with _server(seed=20261222) as graders:
        _ask(graders, "4.2", replaying, prob)
        _ask(graders, "0.1", _central_difference)  # a right answer passes on the grader's inputs
    status, message = graders["verdicts"]["4.2"]
    assert status == "failed" and message.startswith("Exercise 4.2") and message.endswith("seed=20261222)")
    assert graders["verdicts"]["0.1"] == ["passed", ""]


def test_a_second_request_for_a_label_fails_it():
    prob = lqr.random_lqr(seed=0)
    with _server() as run:
        _ask(run, "4.2", _lqr_gradient, prob)
        _ask(run, "4.2", _lqr_gradient, prob)  # a student cell calling the check again
    status, message = run["verdicts"]["4.2"]
    assert status == "failed" and "asked the grader 2 times" in message
    assert run["reports"][0] == ("4.2", ["passed", ""])  # the first request's verdict, then the failure


def _not_json(conn):
    body = b"not json"
    conn.sendall(len(body).to_bytes(8, "big") + body)


def _oversize(conn):
    conn.sendall((answers.MESSAGE_BYTES + 1).to_bytes(8, "big"))
    conn.shutdown(socket.SHUT_WR)  # and no body: a server that waited for one would see the channel close


def _not_a_list(conn):
    answers.send(conn, ["an", "array"])


def _no_answer(conn):
    answers.send(conn, {"what": "no answer"})


def _forged_type(conn):
    answers.send(conn, {"answer": {"t": "dataclass", "type": "dpgcore.lqr.Nothing", "v": {}}})


def _closed(conn):
    conn.shutdown(socket.SHUT_RDWR)  # the kernel died in the middle of the check


@pytest.mark.parametrize("reply, named", [
    (_not_json, "not JSON"), (_oversize, "over the limit"), (_not_a_list, "not a JSON object"),
    (_no_answer, "not an answer"), (_forged_type, "cannot be read"), (_closed, "closed the channel"),
])
def test_a_broken_reply_leaves_the_exercise_not_graded_and_the_server_goes_on(reply, named):
    prob = lqr.random_lqr(seed=0)
    with _server() as run:
        with contextlib.closing(_connect(run["path"])) as conn:
            _hello(conn, label="again")
            assert answers.receive(conn)["call"] == "fn"
            reply(conn)
            with contextlib.suppress(answers.ChannelError):
                answers.receive(conn)  # the server's last word ("done"), unless the peer is gone
        _ask(run, "4.2", _lqr_gradient, prob)  # the next notebook cell's check is served as usual
    status, message = run["verdicts"]["again"]
    assert status == "failed" and message.startswith("Exercise again not graded:") and named in message, message
    assert run["verdicts"]["4.2"] == ["passed", ""]


@pytest.mark.parametrize("hello, named", [
    ({"values": {"prob": {"t": "fn", "module": "os", "name": "system"}}}, "values cannot be read"),
    ({"problems": ["`prob` is an object of type Mine"]}, "`prob` is an object of type Mine"),
    ({"functions": "fn"}, "malformed"),
])
def test_a_malformed_request_is_not_graded_and_names_why(hello, named):
    with _server() as run:
        with contextlib.closing(_connect(run["path"])) as conn:
            _hello(conn, **hello)
            assert answers.receive(conn) == {"done": True}
    status, message = run["verdicts"]["4.2"]
    assert status == "failed" and "not graded" in message and named in message, message


def test_the_students_errors_and_in_place_changes_reach_the_check_as_in_the_kernel():
    prob = lqr.random_lqr(seed=0)

    def not_done(*args):
        raise NotImplementedError("Exercise 4.2")

    def crashes(A, B, R, gamma, K, P, Sigma):
        return A @ np.ones((7, 7))  # a shape mistake, on the student's own line

    def changes_p(A, B, R, gamma, K, P, Sigma):
        out = _lqr_gradient(A, B, R, gamma, K, P, Sigma)
        P *= 2.0
        return out

    checks = {label: LQR_CHECK for label in ("not done", "crashes", "changes")}
    with _server(checks) as run:
        for label, fn in (("not done", not_done), ("crashes", crashes), ("changes", changes_p)):
            _ask(run, label, fn, prob)
    verdicts = run["verdicts"]
    assert "is not done yet" in verdicts["not done"][1]
    assert "numpy raised ValueError" in verdicts["crashes"][1]
    assert "(in your code: `return A @ np.ones((7, 7))" in verdicts["crashes"][1]
    assert "changed its input `P` in place" in verdicts["changes"][1]


def test_a_check_that_traces_the_function_sees_what_a_numpy_function_gives():
    # 9.1 differentiates through the student's target to see that no gradient flows back; across the channel
    # jax cannot trace the kernel's function, and the check sees the error a numpy function would raise
    source = ("try:\n    jax.grad(lambda p: fn(p))(1.0)\nexcept TypeError as err:\n"
              "    assert \"across the grader's channel\" in str(err), str(err)\nelse:\n"
              "    raise AssertionError('traced')\n")
    traced = {"source": source, "library": {"jax": ["jax", None]}, "student": ["fn"]}
    with _server({"t": traced}) as run:
        answers.answer_grader(run["path"], "t", {"fn": lambda g: 0.0}, {}, [])
    assert run["verdicts"]["t"] == ["passed", ""]


def _reparameterized(mean, log_var, eps):  # Exercise 13.2's solution
    return mean + jnp.exp(0.5 * log_var) * eps


def _actor_loss_detached(actor, critic, obs, action_scale, action_offset):  # 6.2: the right value, no gradient
    actions = jax.lax.stop_gradient(networks.actor_apply(actor, obs, action_scale, action_offset))
    return -jnp.mean(networks.critic_apply(critic, obs, actions)[0])


def _served(label, check):
    return {"source": f"checks.{check}(fn)", "library": {"checks": ["dpgcore.checks", None]}, "student": ["fn"]}


def test_a_check_that_differentiates_the_function_runs_its_probe_in_the_kernel():
    # 6.2 and 13.2 take jax.grad of the student's function: the server asks the kernel to run the named probe
    checks = {"6.2": _served("6.2", "actor_loss"), "6.2 detached": _served("6.2", "actor_loss"),
              "13.2": _served("13.2", "reparameterized_sample"), "13.2 numpy": _served("13.2", "reparameterized_sample")}
    numpy_inside = lambda m, lv, e: np.asarray(m) + np.exp(0.5 * np.asarray(lv)) * np.asarray(e)  # noqa: E731
    # the checks' own seeds: at some (seed=5) 6.2 fails even the library's loss, a float32 gradient at 1.4e-4 > 1e-4
    with _server(checks) as run:
        _ask(run, "6.2", agent_lib.actor_loss)
        _ask(run, "6.2 detached", _actor_loss_detached)
        _ask(run, "13.2", _reparameterized)
        _ask(run, "13.2 numpy", numpy_inside)
    verdicts = run["verdicts"]
    assert verdicts["6.2"] == ["passed", ""] and verdicts["13.2"] == ["passed", ""], str(verdicts)
    assert verdicts["6.2 detached"][0] == "failed" and "zero gradient" in verdicts["6.2 detached"][1]
    status, message = verdicts["13.2 numpy"]
    assert status == "failed" and message.startswith("Exercise 13.2 (gradient): jax.grad failed on your function"), message


@pytest.mark.parametrize("probe", ["no_such_probe", "dpgcore.checks._probes.actor_loss_gradient", "os.system", "run",
                                   "__class__", 3])
def test_a_request_for_a_probe_not_in_the_probes_module_is_refused_by_the_kernel(probe):
    calls = []
    source = f"fn.__dpg_probe__({probe!r}, 'echo refused')"  # the grader's check, naming a probe it should not
    with _server({"t": {"source": source, "library": {}, "student": ["fn"]}}) as run:
        answers.answer_grader(run["path"], "t", {"fn": lambda *args: calls.append(args)}, {}, [])
    status, message = run["verdicts"]["t"]
    assert status == "failed" and message.startswith("Exercise t not graded:") and "no probe" in message, message
    assert calls == []  # the student's function never ran


def test_the_server_process_serves_until_its_stdin_closes():
    folder = tempfile.mkdtemp(prefix="dpgv-test-", dir="/tmp" if os.path.isdir("/tmp") else None)
    path = os.path.join(folder, "s")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(4)
    try:
        server = subprocess.Popen([sys.executable, "-m", "dpgcore.checks._replay", "--serve", str(listener.fileno())],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  pass_fds=(listener.fileno(),))
        listener.close()
        server.stdin.write((json.dumps({"checks": CHECKS}) + "\n").encode())
        server.stdin.flush()
        answers.answer_grader(path, "4.2", {"fn": _lqr_gradient}, {"prob": answers.encode(lqr.random_lqr(seed=0))}, [])
        out, err = server.communicate(timeout=300)  # closes stdin: the notebook is gone
    finally:
        listener.close()
        shutil.rmtree(folder, ignore_errors=True)
    assert server.returncode == 0, err.decode()[-2000:]
    assert [json.loads(line) for line in out.decode().splitlines()] == [{"label": "4.2", "verdict": ["passed", ""]}]

