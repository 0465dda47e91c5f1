"""One BLAS thread for every mpflight process.

The estimators, the MPC and the mp-QP solver work on matrices of a few to a few hundred rows,
where BLAS threads only add overhead: OpenBLAS's worker threads spin after each call, and on two
cores they compete with the bridge and the companion. Measured (docs/flightstack.md): one MHE
window set-up (``cho_solve``) cost 4.5 ms of process CPU with the default threads against 0.1 ms
with one. Called before numpy is imported by the entry points (``mpflight``, ``python -m
companion``, ``python -m sim_bridge``); a value the user set wins.
"""
from __future__ import annotations

import os

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """Set each of :data:`BLAS_VARS` to 1 unless already set (effective only before numpy loads)."""
    for var in BLAS_VARS:
        os.environ.setdefault(var, "1")
