"""Settings of the whole test session.

``make test`` runs the suite on both cores with pytest-xdist (``-n 2 --dist loadgroup``): the tests that share an
expensive module fixture, or that must not overlap (the Ray grids), carry an ``xdist_group`` mark and run on one
worker; every other test goes to whichever worker is free. On an xdist worker the longest tests are collected first,
so that neither worker is still on one of them when the other has run out of tests; a run without xdist keeps the
files' order.

Each xdist worker, and every process it starts, runs its numerical libraries (torch's OpenMP and MKL, NumPy's
OpenBLAS) on one thread unless the environment says otherwise: two workers on two cores are the whole machine, and
an OpenMP thread that waits for a core spins, which made the Ray and training tests several times slower.
"""

from __future__ import annotations

import os

import pytest

#: Set before any test module imports NumPy or torch (which read them once, at import) and inherited by the
#: subprocesses the tests start (pbc-train, the experiment scripts, Ray's workers).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
if "PYTEST_XDIST_WORKER" in os.environ:
    for _name in THREAD_VARIABLES:
        os.environ.setdefault(_name, "1")

#: The tests of half a minute or more on the 2-core machine, longest first (docs/developer.md lists the slowest).
#: Only the order of an xdist run depends on this list: a test renamed here just loses its head start.
LONGEST_FIRST = (
    # an xdist_group's first test here brings the whole group forward (its tests run on one worker)
    "tests/test_zoo.py::test_zoo_train_writes_its_run_folders",
    "tests/test_sweep.py::test_a_grid_killed_mid_way_and_rerun_gives_the_same_tables_without_retraining",
    "tests/test_certified.py::test_any_damping_learner_keeps_the_storage_non_increasing_along_solve_ivp[track]",
    "tests/test_certified.py::"
    "test_any_follower_damping_learner_keeps_the_followers_storage_non_increasing_along_solve_ivp",
    "tests/test_checkpoint.py::test_a_run_killed_three_times_and_resumed_equals_the_uninterrupted_run[ppo]",
    "tests/test_checkpoint.py::test_a_run_killed_three_times_and_resumed_equals_the_uninterrupted_run[sac]",
    "tests/test_formation_marl.py::test_script_end_to_end_resumes_and_is_deterministic",
    "tests/test_certified.py::test_formation_certified_experiment_trains_selects_and_tests[damping]",
    "tests/test_formation.py::test_stabilization_figures",
    "tests/test_formation_bounds.py::test_a_tiny_run_writes_every_row_and_starts_its_search_from_the_preset",
    "tests/test_formation.py::test_scenario_series_shapes",
    "tests/test_rl_protocol.py::test_the_pure_rl_search_resumes_and_writes_its_best_trial",
    "tests/test_stress_plants.py::test_a_tiny_run_writes_every_row_and_refuses_unknown_plants",
    "tests/test_residual_bounds.py::test_a_tiny_run_writes_every_row_and_starts_its_search_from_the_preset",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if "PYTEST_XDIST_WORKER" not in os.environ:  # set in xdist's workers, which collect for the scheduler
        return
    rank = {nodeid: index for index, nodeid in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid, len(rank)))  # stable: the rest keep their order
