"""Speed of the exact theory computations: prints figures, asserts nothing.

    python benchmarks/bench_theory.py
"""

from __future__ import annotations

import time

import numpy as np

from dpgcore import lqr, tabular


def _time(fn, repeats: int = 20) -> float:
    fn()  # compile
    start = time.perf_counter()
    for _ in range(repeats):
        out = fn()
        getattr(out, "block_until_ready", lambda: None)()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    for n, m in [(50, 2), (200, 2), (200, 3)]:
        mdp = tabular.random_mdp(seed=0, n_states=n, action_dim=m, gamma=0.99)
        actions = np.random.default_rng(0).normal(size=(n, m))
        print(f"tabular.dpg_gradient, {n} states, {m}-d actions: {1e3 * _time(lambda: tabular.dpg_gradient(mdp, actions)):7.2f} ms")
    mdp = tabular.random_mdp(seed=0, n_states=50, action_dim=2, gamma=0.9)
    actions = np.zeros((50, 2))
    print(f"tabular.stochastic_pg, 50 states, 2-d actions, 20x20 quadrature: {1e3 * _time(lambda: tabular.stochastic_pg(mdp, actions, 0.1)):7.2f} ms")
    prob = lqr.random_lqr(seed=0, n=6, m=3, gamma=0.99)
    K = lqr.optimal_gain(prob)
    print(f"lqr.cost_gradient, n = 6, m = 3: {1e3 * _time(lambda: lqr.cost_gradient(prob, K)):7.2f} ms")


if __name__ == "__main__":
    main()
