"""The entry points' BLAS policy: one thread in the process and in its children, unless the operator
said otherwise."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from runtime.graph.threads import ENV_VARS, single_threaded_blas

CHILD = (
    "import numpy, threadpoolctl\n"
    "print([i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'])"
)


def _blas_threads() -> list[int]:
    return [int(i["num_threads"]) for i in threadpool_info() if i.get("user_api") == "blas"]


def test_one_blas_thread_inside_and_for_children(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ENV_VARS:
        monkeypatch.delenv(name, raising=False)
    assert np.ones(2) @ np.ones(2) == 2.0  # numpy's BLAS is loaded
    before = _blas_threads()
    with single_threaded_blas():
        assert _blas_threads() and set(_blas_threads()) == {1}
        assert all(os.environ[name] == "1" for name in ENV_VARS)
        child = subprocess.run(
            [sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, timeout=60
        )
        threads = ast.literal_eval(child.stdout.strip())
        assert threads and set(threads) == {1}
    assert _blas_threads() == before


def test_the_operators_thread_count_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    with single_threaded_blas():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "2"
        assert set(_blas_threads()) == {2}
