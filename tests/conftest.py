"""Shared pytest configuration.

Markers: ``slow`` (long studies) and ``benchmark`` are excluded from the default run by
``pyproject.toml``; run them with ``pytest -m slow`` or ``pytest -m benchmark``.
"""

from contract.threads import one_blas_thread

# as every mpflight process runs (contract/threads.py): measured here, the estimation tests took
# 220 s with OpenBLAS's default threads and 41 s with one. Before anything imports numpy.
one_blas_thread()
