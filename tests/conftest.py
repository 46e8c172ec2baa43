"""Suite-wide settings. Shared helpers live in tests/helpers.py.

Hypothesis profiles for the property-based fuzz tests (tests/test_fuzz.py): `default` keeps the
default test command quick; `long` is the thorough run, `10k` a 10,000-example one:
    .venv/bin/python -m pytest tests/test_fuzz.py --hypothesis-profile=long
"""
from hypothesis import HealthCheck, settings

settings.register_profile("default", max_examples=150, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=50000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("10k", max_examples=10000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("default")
