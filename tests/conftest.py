import os

from hypothesis import HealthCheck, settings

# Property tests run at least 200 examples each; QMANIP_EXAMPLES raises it locally.
settings.register_profile(
    "qmanip",
    max_examples=int(os.environ.get("QMANIP_EXAMPLES", "200")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.load_profile("qmanip")
