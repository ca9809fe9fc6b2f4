"""SitlOptions: defaults, validation messages, scenario files, the autopilot keyword."""

import inspect
import math

import pytest

from dmrac.errors import ConfigError
from dmrac.plant_sitl import Plant
from dmrac.testing import SitlOptions
from dmrac.testing.harness import load_plant_config, plant_kwargs


def test_defaults_are_px4_default_scenario_real_time():
    opts = SitlOptions()
    assert (opts.scenario, opts.autopilot, opts.clock, opts.speed, opts.seed) == (
        "default",
        "px4",
        "realtime",
        1.0,
        0,
    )
    assert opts.plant_clock == ("realtime", 1.0)
    assert plant_kwargs(opts) == {"clock": "realtime", "speed": 1.0, "seed": 0}


@pytest.mark.parametrize(
    "options, message",
    [
        ({"clock": "fast"}, r"dmrac_sitl\.clock: expected one of \['realtime', 'speed', 'lock"),
        ({"clock": "speed", "speed": 0}, r"dmrac_sitl\.speed: expected a positive factor"),
        ({"clock": "lockstep", "speed": 3}, r"dmrac_sitl\.speed: expected 1 with clock='lockstep'"),
        ({"seed": -1}, r"dmrac_sitl\.seed: expected an integer in"),
        ({"seed": 1.5}, r"dmrac_sitl\.seed"),
        ({"autopilot": "apm"}, r"dmrac_sitl\.autopilot: expected one of \['px4', 'ardupilot'\]"),
        ({"keep_run_dir": "yes"}, r"dmrac_sitl\.keep_run_dir: expected true or false"),
        ({"overrides": [1]}, r"dmrac_sitl\.overrides: expected a table"),
        ({"scenario": ""}, r"dmrac_sitl\.scenario"),
        ({"wind": 3}, r"config dmrac_sitl\.wind: unknown option \(known: \[.autopilot"),
    ],
)
def test_bad_options_name_the_option_and_value(options, message):
    with pytest.raises(ConfigError, match=message):
        SitlOptions.from_mapping(options)


def test_speed_clock_and_merging():
    fast = SitlOptions(clock="speed", speed=4)
    assert fast.plant_clock == ("realtime", 4.0)
    assert (
        SitlOptions(clock="speed", speed=math.inf)
        .describe()
        .endswith("as fast as possible, seed 0")
    )
    # a parameter that switches to lockstep drops the marker's speed
    assert fast.merged({"clock": "lockstep"}).plant_clock == ("lockstep", 1.0)
    assert fast.merged({"seed": 7}) == SitlOptions(clock="speed", speed=4.0, seed=7)


def test_scenarios_by_name_file_and_overrides(tmp_path):
    assert load_plant_config(SitlOptions(scenario="calm")).model.wind.mean_speed_m_s == 0.0
    overrides = {"px4": {"com_of_loss_t": 2.5}}
    paper = load_plant_config(SitlOptions(scenario="paper", overrides=overrides))
    assert paper.model.true.mass_scale == 1.3 and paper.px4.com_of_loss_t == 2.5
    mine = tmp_path / "gusty.toml"
    mine.write_text("[wind]\nmean_speed_m_s = 7.5\n")
    cfg = load_plant_config(SitlOptions(scenario=mine))
    assert cfg.model.wind.mean_speed_m_s == 7.5
    assert cfg.model.wind.direction_from_deg == 270.0  # the rest from `default`
    assert load_plant_config(SitlOptions(scenario=str(mine))).model.wind.mean_speed_m_s == 7.5
    with pytest.raises(ConfigError, match=r"config file '.*missing\.toml': not found"):
        load_plant_config(SitlOptions(scenario=tmp_path / "missing.toml"))
    with pytest.raises(ConfigError, match=r"config wind\.mean_speed_m_s"):
        load_plant_config(SitlOptions(overrides={"wind": {"mean_speed_m_s": -1.0}}))


def test_autopilot_personality_reaches_the_plant_only_when_it_takes_one():
    opts = SitlOptions(autopilot="ardupilot", clock="lockstep", seed=3)
    if "autopilot" in inspect.signature(Plant).parameters:
        assert plant_kwargs(opts) == {
            "clock": "lockstep",
            "speed": 1.0,
            "seed": 3,
            "autopilot": "ardupilot",
        }
    else:
        with pytest.raises(ConfigError, match="'ardupilot' is not offered by this version"):
            plant_kwargs(opts)
    assert "autopilot" not in plant_kwargs(SitlOptions(autopilot="px4"))
