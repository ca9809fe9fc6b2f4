"""The pytest plugin (entry point ``pytest11: dmrac``): the ``dmrac_sitl`` fixture.

    async def test_square(dmrac_sitl):                 # MAVSDK, real time by default
        await fly_square(dmrac_sitl.client_url)
        assert_landed_disarmed(dmrac_sitl.truth())

    @pytest.mark.dmrac_sitl(clock="lockstep", scenario="calm", seed=3)
    def test_hover(dmrac_sitl): ...                    # options by marker

    @pytest.mark.parametrize("dmrac_sitl", [{"clock": "speed", "speed": 4}], indirect=True)
    def test_fast(dmrac_sitl): ...                     # ... or by parameter (over the marker)

    def test_two(dmrac_sitl_factory):                  # several plants, or a later start
        a, b = dmrac_sitl_factory(seed=1), dmrac_sitl_factory(seed=2)

Each plant records into its own run directory (under pytest's temporary directory, or
``--dmrac-runs DIR``). It is removed when the test passes; when the test fails (or the
plant thread did) it is kept and its path is added to the test's report. ``--dmrac-keep-runs``
or the option ``keep_run_dir=True`` keep it always. An ``async def`` test that uses these
fixtures runs in its own event loop (no async plugin needed; tests marked for
pytest-asyncio or anyio are left to them).

This module is imported by every pytest session where dmrac is installed: it imports
nothing heavy until a test asks for a plant.
"""

from __future__ import annotations

import asyncio
import inspect
import re
import tempfile
from pathlib import Path

import pytest

FIXTURES = ("dmrac_sitl", "dmrac_sitl_factory")
MARKER = "dmrac_sitl"
_REPORTS = pytest.StashKey[dict]()
_HANDLES = pytest.StashKey[list]()
_SECTION = "dmrac_sitl"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("dmrac", "dmrac SITL plant (dmrac_sitl fixture)")
    group.addoption(
        "--dmrac-keep-runs",
        action="store_true",
        help="keep the run directory of every dmrac_sitl plant (default: failed tests' only)",
    )
    group.addoption(
        "--dmrac-runs",
        metavar="DIR",
        type=Path,
        help="make dmrac_sitl run directories in DIR (default: pytest's temporary directory)",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        f"{MARKER}(scenario=, autopilot=, clock=, speed=, seed=, overrides=, keep_run_dir=): "
        "options of the dmrac_sitl fixture (see dmrac.testing.SitlOptions)",
    )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    item.stash.setdefault(_REPORTS, {})[report.when] = report
    handles = item.stash.get(_HANDLES, [])
    if report.failed and handles:
        lines = [f"run directory (kept): {sitl.run_dir}" for sitl in handles]
        report.sections.append((_SECTION, "\n".join(lines)))
    return report


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function):
    """Run an ``async def`` test that uses the plant in an event loop of its own."""
    func = pyfuncitem.obj
    if not inspect.iscoroutinefunction(func) or not set(FIXTURES) & set(pyfuncitem.fixturenames):
        return None
    if pyfuncitem.get_closest_marker("asyncio") or pyfuncitem.get_closest_marker("anyio"):
        return None  # pytest-asyncio / anyio run it
    kwargs = {name: pyfuncitem.funcargs[name] for name in pyfuncitem._fixtureinfo.argnames}
    asyncio.run(func(**kwargs))
    return True


def _test_failed(item: pytest.Item) -> bool:
    reports = item.stash.get(_REPORTS, {})
    return any(r.failed for r in reports.values())


def _run_dir(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    name = re.sub(r"[^\w.-]+", "_", request.node.name)[:60]
    root = request.config.getoption("--dmrac-runs")
    if root is not None:
        root.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f"{name}-", dir=root))
    return tmp_path_factory.mktemp(f"dmrac_sitl-{name}", numbered=True)


@pytest.fixture
def dmrac_sitl_factory(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """``dmrac_sitl_factory(**options)`` -> a started :class:`dmrac.testing.Sitl`; every
    plant it started is stopped at the end of the test (see the module docstring)."""
    from dmrac.testing.harness import start_sitl
    from dmrac.testing.options import SitlOptions

    started = request.node.stash.setdefault(_HANDLES, [])
    mine = []

    def start(**options):
        sitl = start_sitl(SitlOptions.from_mapping(options), _run_dir(request, tmp_path_factory))
        started.append(sitl)
        mine.append(sitl)
        return sitl

    yield start
    keep_all = request.config.getoption("--dmrac-keep-runs")
    failed = _test_failed(request.node)
    errors = []
    for sitl in mine:
        kept = sitl.close(keep=keep_all or failed)
        if kept is not None:
            request.node.user_properties.append(("dmrac_sitl_run_dir", str(kept)))
        if sitl.error is not None:
            errors.append(f"plant thread failed: {sitl.error!r} (run directory: {kept})")
    if errors:
        pytest.fail("\n".join(errors), pytrace=False)


@pytest.fixture
def dmrac_sitl(request: pytest.FixtureRequest, dmrac_sitl_factory):
    """A started :class:`dmrac.testing.Sitl`, with the options of the ``dmrac_sitl``
    markers (module, class, function; the nearest wins) and of ``request.param``."""
    from dmrac.testing.options import SitlOptions

    options: dict = {}
    for marker in reversed(list(request.node.iter_markers(MARKER))):
        if marker.args:
            raise pytest.UsageError(f"@pytest.mark.{MARKER} takes keywords only: {marker.args}")
        options.update(marker.kwargs)
    param = getattr(request, "param", None)
    if isinstance(param, SitlOptions):
        param = {name: getattr(param, name) for name in param.__dataclass_fields__}
    if param is not None:
        if not isinstance(param, dict):
            raise pytest.UsageError(f"dmrac_sitl parameter: expected a dict of options: {param!r}")
        options.update(param)
    return dmrac_sitl_factory(**options)
