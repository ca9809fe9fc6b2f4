"""Shared fixtures over tests/support.py: free UDP ports, a plant factory and pymavlink
clients of it; the summary lines tests report (``tests.support.SUMMARY_KEY`` on a
report's user_properties), printed at the end of the run, also from pytest-xdist's workers.

The suite runs with one thread in every BLAS pool (numpy's and scipy's OpenBLAS) and in
OpenMP (torch), as the companion does: on a shared 2-core machine OpenBLAS's pool makes
small eigh/matmul calls slower at random. The pools read these variables when their
library loads, so they are set here, before this file's imports load numpy (pytest's own
plugins do not); subprocesses of the tests inherit them.
"""

from __future__ import annotations

import os

for _pool in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ[_pool] = "1"

import pytest  # noqa: E402

from tests.support import (  # noqa: E402
    SUMMARY_KEY,
    Client,
    free_udp_port,
    make_plant,
    plant_port,
)

#: section -> line name -> (text, loud): what the reports carried
_SUMMARY: dict[str, dict[str, tuple[str, bool]]] = {}


def pytest_runtest_logreport(report):
    for key, value in report.user_properties:
        if key == SUMMARY_KEY:
            section, name, text, loud = value
            _SUMMARY.setdefault(section, {})[name] = (text, loud)


def pytest_terminal_summary(terminalreporter):
    for section, lines in _SUMMARY.items():
        terminalreporter.section(section)
        for text, loud in lines.values():
            if loud:
                terminalreporter.write_sep("!", text, red=True)
            else:
                terminalreporter.write_line(text)


def _work_unit(item) -> str:
    """What one xdist worker runs together: the item's xdist group, else its module."""
    mark = item.get_closest_marker("xdist_group")
    if mark is not None:
        return f"group {mark.kwargs.get('name', mark.args[0] if mark.args else '')}"
    return item.nodeid.split("::", 1)[0]


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    """Long work first: the modules and xdist groups that hold a ``slow`` test move to the
    front, each kept whole and in collection order, so the workers end on short tests and
    not on a long module handed out last (xdist hands the work out in this order)."""
    slow = {_work_unit(item) for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: _work_unit(item) not in slow)  # stable


@pytest.fixture
def free_port():
    """``free_port()`` -> a UDP port on 127.0.0.1 that is free now."""
    return free_udp_port


@pytest.fixture
def plant():
    """``plant(scenario="calm", overrides=None, clock="lockstep", ..., autopilot=None)`` -> a
    started Plant (the arguments of :func:`tests.support.make_plant`).

    It listens on ``udpin://127.0.0.1:<free port>`` unless ``links`` is given, and is
    stopped (and checked to have run without error) at the end of the test.
    """
    started = []

    def make(*args, **kwargs):
        p = make_plant(*args, **kwargs)
        started.append(p.start())
        return p

    yield make
    for p in started:
        p.stop()
    for p in started:
        assert p.error is None, f"plant thread failed: {p.error!r}"


@pytest.fixture
def client():
    """``client(plant)`` -> a Client connected (heartbeat seen) to the plant's udpin port."""
    made = []

    def make(plant, **kwargs) -> Client:
        c = Client(plant_port(plant), **kwargs)
        made.append(c)
        c.wait_heartbeat()
        return c

    yield make
    for c in made:
        c.close()
