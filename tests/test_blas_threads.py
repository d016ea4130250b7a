"""BLAS runs single-threaded by default (``SHM_BLAS_THREADS``), whatever was imported first —
scipy's own OpenBLAS included, which loads with scipy.linalg after ``import shm``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = """
import json
{first}
import shm
import scipy.linalg, scipy.sparse.linalg
from threadpoolctl import threadpool_info
print(json.dumps([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
"""


@pytest.mark.parametrize(("first", "threads"), [("", None), ("import numpy", None),
                                                ("import numpy, scipy.linalg", "2")])
def test_every_blas_gets_the_configured_threads(first, threads):
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                        "SHM_BLAS_THREADS")}
    if threads:
        env["SHM_BLAS_THREADS"] = threads
    out = subprocess.run([sys.executable, "-c", PROBE.format(first=first)], env=env,
                         capture_output=True, text=True, check=True)
    counts = json.loads(out.stdout)
    assert counts and all(n == int(threads or 1) for n in counts), (first, counts)
