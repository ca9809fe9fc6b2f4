"""The pytest plugin as users meet it: test files run by a pytest of their own.

Each test writes a file of user tests and runs pytest on it in a subprocess (pytester),
where the plugin comes in through its ``pytest11`` entry point, not through this suite.
"""

import json
import re

import pytest

pytest_plugins = ["pytester"]

PORTS_FILE = "ports.jsonl"

RECORD = f'''
import json, os

def record(sitl, name):
    with open(os.path.join(os.environ["PORTS_DIR"], "{PORTS_FILE}"), "a") as fh:
        fh.write(json.dumps({{"test": name, "client": sitl.client_port,
                              "plant": sitl.plant_port, "pid": os.getpid()}}) + "\\n")
'''


def run(pytester, *args, timeout=240):
    pytester.makefile(".ini", pytest="[pytest]\naddopts = -p no:cacheprovider\n")
    return pytester.runpytest_subprocess(*args, timeout=timeout)


def ports(pytester):
    path = pytester.path / PORTS_FILE
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(autouse=True)
def ports_dir(pytester, monkeypatch):
    monkeypatch.setenv("PORTS_DIR", str(pytester.path))


@pytest.mark.timeout(300)
def test_options_by_marker_parameter_and_factory_and_an_async_test(pytester):
    pytester.makepyfile(
        test_user=RECORD
        + """
import pytest

pytestmark = pytest.mark.dmrac_sitl(scenario="calm", seed=4)

def test_module_marker(dmrac_sitl):
    record(dmrac_sitl, "module")
    assert (dmrac_sitl.options.scenario, dmrac_sitl.options.seed) == ("calm", 4)
    assert dmrac_sitl.options.clock == "realtime"

@pytest.mark.dmrac_sitl(clock="lockstep", seed=9)
def test_function_marker_wins(dmrac_sitl):
    record(dmrac_sitl, "function")
    assert (dmrac_sitl.options.clock, dmrac_sitl.options.seed) == ("lockstep", 9)
    assert dmrac_sitl.push(0.5).time_s == pytest.approx(0.5)

@pytest.mark.parametrize("dmrac_sitl", [{"clock": "speed", "speed": 3}], indirect=True)
def test_parameter_over_marker(dmrac_sitl):
    assert (dmrac_sitl.options.clock, dmrac_sitl.options.speed) == ("speed", 3.0)
    assert dmrac_sitl.options.scenario == "calm"

def test_factory_starts_several(dmrac_sitl_factory):
    a = dmrac_sitl_factory(clock="lockstep")
    b = dmrac_sitl_factory(clock="lockstep", scenario="paper")
    record(a, "factory-a"); record(b, "factory-b")
    assert b.truth().time_s == 0.0 and a.push(0.2).time_s > 0.19

async def test_async_without_an_async_plugin(dmrac_sitl):
    import asyncio
    t0 = dmrac_sitl.time_s
    await asyncio.sleep(0.3)            # the plant runs while the test awaits
    truth = await dmrac_sitl.push_async(0.2)
    assert truth.time_s > t0 + 0.4
"""
    )
    result = run(pytester, "-v")
    result.assert_outcomes(passed=5)
    seen = ports(pytester)
    assert len(seen) == 4
    all_ports = [p["client"] for p in seen] + [p["plant"] for p in seen]
    assert len(set(all_ports)) == len(all_ports), seen


@pytest.mark.timeout(300)
def test_failed_tests_keep_their_run_directory_and_report_it(pytester):
    runs = pytester.path / "runs"
    pytester.makepyfile(
        test_user="""
import pytest

@pytest.mark.dmrac_sitl(clock="lockstep")
def test_passes(dmrac_sitl):
    dmrac_sitl.push(0.1)

@pytest.mark.dmrac_sitl(clock="lockstep")
def test_fails(dmrac_sitl):
    dmrac_sitl.push(0.1)
    assert dmrac_sitl.truth().altitude_m > 1.0, "never took off"

@pytest.mark.dmrac_sitl(clock="warp")
def test_bad_option(dmrac_sitl):
    pass
"""
    )
    result = run(pytester, f"--dmrac-runs={runs}")
    result.assert_outcomes(passed=1, failed=1, errors=1)
    text = result.stdout.str()
    kept = re.findall(r"run directory \(kept\): (\S+)", text)
    assert len(kept) == 1 and "test_fails" in kept[0], text
    assert (pytester.path / kept[0]).joinpath("truth.npy").exists()
    assert [p.name for p in runs.iterdir()] == [kept[0].rsplit("/", 1)[-1]]  # passed: removed
    assert "config dmrac_sitl.clock: expected one of" in text

    kept_all = run(pytester, f"--dmrac-runs={runs}", "--dmrac-keep-runs", "-k", "passes")
    kept_all.assert_outcomes(passed=1)
    assert len(list(runs.iterdir())) == 2


@pytest.mark.timeout(300)
def test_parallel_workers_with_xdist_do_not_collide(pytester):
    pytest.importorskip("xdist")
    pytester.makepyfile(
        test_user=RECORD
        + """
import pytest

@pytest.mark.parametrize("n", range(6))
@pytest.mark.dmrac_sitl(clock="lockstep", scenario="calm")
def test_hover(dmrac_sitl, n):
    record(dmrac_sitl, f"hover{n}")
    dmrac_sitl.set_param("MIS_TAKEOFF_ALT", 1.0 + 0.1 * n)
    assert dmrac_sitl.push(1.0).time_s == pytest.approx(1.0)
    assert dmrac_sitl.param("MIS_TAKEOFF_ALT") == pytest.approx(1.0 + 0.1 * n)
"""
    )
    result = run(pytester, "-n", "2")
    result.assert_outcomes(passed=6)
    seen = ports(pytester)
    assert len({p["pid"] for p in seen}) == 2  # two workers shared the tests
    all_ports = [p["client"] for p in seen] + [p["plant"] for p in seen]
    assert len(set(all_ports)) == len(all_ports), seen
