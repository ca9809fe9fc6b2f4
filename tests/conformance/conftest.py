"""The conformance suite's targets: every scenario runs against each of
:data:`tests.conformance.targets.TARGETS` with the same assertions (per autopilot family).

One instance per target serves the whole session (a real ArduCopter needs 30-40 s before
it can arm); each scenario leaves it disarmed on the ground. A real target whose build is
not on this machine is skipped, and the run's summary says so in a line of its own:
``conformance: real px4 NOT RUN (...)``.

Under pytest-xdist every target's scenarios are one group (``xdist_group``: one worker
starts it once); the verdicts travel to the summary on the test reports.
"""

from __future__ import annotations

import pytest

from tests.conformance.targets import TARGETS, NotBuilt, observe_start, start, wait_ready
from tests.support import summary_line

#: target -> why it did not run (in the process that starts the targets)
NOT_RUN: dict[str, str] = {}
RAN: set[str] = set()
SECTION = "conformance"


@pytest.fixture(scope="session", params=TARGETS)
def target(request, tmp_path_factory):
    name = request.param
    if name in NOT_RUN:
        pytest.skip(f"conformance target {name} NOT RUN: {NOT_RUN[name]}")
    try:
        t = start(name, tmp_path_factory.mktemp(name))
    except NotBuilt as exc:
        NOT_RUN[name] = str(exc)
        pytest.skip(f"conformance target {name} NOT RUN: {exc}")
    try:
        observe_start(t)
        client = t.client()
        try:
            wait_ready(client, t.family)
        finally:
            client.close()
    except BaseException:
        tail = t.log_tail()
        t.stop()
        raise RuntimeError(f"target {name} did not get ready; its log ends:\n{tail}") from None
    RAN.add(name)
    yield t
    t.stop()


@pytest.fixture
def client(target):
    """A pymavlink client of ``target`` that asked for the streams the scenarios read."""
    from tests.conformance.targets import ask_streams

    c = target.client()
    c.wait_heartbeat(timeout=10.0)
    ask_streams(c)
    yield c
    c.close()


def _target_of(item) -> str | None:
    callspec = getattr(item, "callspec", None)
    return callspec.params.get("target") if callspec is not None else None


def pytest_collection_modifyitems(config, items):
    """A ``@pytest.mark.family("px4")`` scenario is one family's behaviour: it runs on that
    family's targets only (the other family's behaviour is its own scenario). Each
    target's scenarios are one xdist group."""
    keep, drop = [], []
    for item in items:
        mark = item.get_closest_marker("family")
        name = _target_of(item)
        if mark is not None and name is not None and name.removeprefix("plant-") != mark.args[0]:
            drop.append(item)
            continue
        if name is not None:
            item.add_marker(pytest.mark.xdist_group(f"conformance-{name}"))
            item.add_marker(pytest.mark.slow)  # every target, the plant too, flies real time
        keep.append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """The target's verdict rides on each of its scenarios' reports to the summary."""
    outcome = yield
    name = _target_of(item)
    if name is None or name not in TARGETS:
        return
    report = outcome.get_result()
    if name in NOT_RUN:
        text = f"conformance: real {name} NOT RUN ({NOT_RUN[name]})"
        summary_line(report, SECTION, name, text, loud=True)
    elif name in RAN:
        summary_line(report, SECTION, name, f"conformance: {name} ran")
