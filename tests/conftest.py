import os

# the test session owns its process: numba's OpenMP threads wait passively, as the CLI sets for
# itself (two pytest-xdist workers spinning on two cores made one test 3-7x slower)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from hypothesis import HealthCheck, settings  # noqa: E402

# Property tests run 200 examples each by default; QMANIP_EXAMPLES sets another number (CI: the default),
# and the fuzz tests read QMANIP_FUZZ (test_fuzz.py).
settings.register_profile(
    "qmanip",
    max_examples=int(os.environ.get("QMANIP_EXAMPLES", "200")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.load_profile("qmanip")

# Under pytest-xdist each worker gets its share of numba's threads (one each on two cores): two
# workers that both ran two-thread parallel sweeps left each sweep's threads waiting on the other
# worker's, which made the tests with parallel sweeps 3-7x slower than alone. Tests that compare
# thread counts set them themselves (numba.set_num_threads, up to NUMBA_NUM_THREADS).
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    import numba

    numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS // _workers))
