"""Shared fixtures of the adaptive tests; measured results go into pytest's summary."""

from __future__ import annotations

import pytest

from tests.support import summary_line

#: name -> value; the wing-rock tests record what they measured here
RESULTS: dict[str, float] = {}
SECTION = "adaptive: measured results"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """What a test measured rides on its report to the summary."""
    outcome = yield
    if call.when != "call":
        return
    report = outcome.get_result()
    for key, value in RESULTS.items():
        summary_line(report, SECTION, key, f"{key:60s} {value:.4g}")
    RESULTS.clear()
