import os

from hypothesis import HealthCheck, settings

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
