"""Shared settings and helpers for the test-suite."""

import os

from hypothesis import HealthCheck, settings

# CI (CI=true) runs every property with more examples; a developer's run stays quick.
# TOPO_SLAM_HYPOTHESIS_PROFILE picks one by name.
settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(
    os.environ.get("TOPO_SLAM_HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev")
)
