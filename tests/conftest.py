import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MASTERS = ROOT / "course" / "masters"
NOTEBOOKS = ROOT / "notebooks"

# Notebooks executed by tests must not fight over the two cores with BLAS threads.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")


@pytest.fixture
def rng():
    return __import__("numpy").random.default_rng(20261213)
