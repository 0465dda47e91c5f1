"""Shared pytest configuration.

Markers: ``slow`` (long studies) and ``benchmark`` are excluded from the default run by
``pyproject.toml``; run them with ``pytest -m slow`` or ``pytest -m benchmark``.
"""

from contract.threads import one_blas_thread

# as every mpflight process runs (contract/threads.py): measured here, the estimation tests took
# 220 s with OpenBLAS's default threads and 41 s with one. Before anything imports numpy.
one_blas_thread()


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def calm_flight(tmp_path_factory):
    """``mpflight fly`` of the default mission in calm air, seed 1: flown once for the session
    (tests/test_fly.py and tests/test_air_data_calm.py read it; a full SITL flight)."""
    from tests.fly_helpers import fly
    return fly(tmp_path_factory.mktemp("calm"), "calm", "--seed", "1")
