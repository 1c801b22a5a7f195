"""Test-wide configuration: hypothesis profiles.

``CI=true`` selects a derandomised profile, so a CI run explores the same examples every
time; locally hypothesis explores new ones on each run.
"""

import os

from hypothesis import HealthCheck, settings

settings.register_profile("dev", deadline=None)
settings.register_profile(
    "ci",
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")
