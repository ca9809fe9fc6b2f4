"""The link impairment: each channel's rules on their own, then the plant over real UDP in
lockstep (delay in simulated time, the ack's way through a lossy uplink, seeded repeats),
the outage from the config and the ``dmrac sitl --link-*`` options."""

from __future__ import annotations

import argparse
import random
from collections import Counter

import numpy as np
import pytest

from dmrac.errors import ConfigError, UserError
from dmrac.plant_sitl import load_scenario
from dmrac.plant_sitl.cli import add_arguments, impairment_overrides
from dmrac.plant_sitl.config import ImpairmentConfig
from dmrac.plant_sitl.impairment import REORDER_HOLD_MAX_S, Channel
from dmrac.protocols import lockstep
from dmrac.protocols.mavlink import mavlink2

PERIOD_S = 0.02  # the frame period of the calm scenario


def channel(seed: int = 0, **settings) -> tuple[Channel, Counter]:
    stats: Counter = Counter()
    return Channel(ImpairmentConfig(**settings), random.Random(seed), stats, "uplink"), stats


def run(ch: Channel, n: int, spacing_s: float = 0.001, until_s: float = 10.0):
    """Submit items 0..n-1 every ``spacing_s``; (time released, item) of everything out."""
    out = []
    steps = int(round(until_s / spacing_s))
    for k in range(steps + 1):
        t = k * spacing_s
        if k < n:
            ch.submit(t, k)
        out.extend((t, item) for item in ch.release(t))
    return out


def test_loss_drops_about_its_share_and_the_same_seed_drops_the_same():
    ch, stats = channel(seed=1, loss=0.2)
    out = [item for _, item in run(ch, 5000)]
    assert stats["impairment.uplink.datagrams"] == 5000
    assert stats["impairment.uplink.lost"] == 5000 - len(out)
    assert 0.18 < stats["impairment.uplink.lost"] / 5000 < 0.22
    again, _ = channel(seed=1, loss=0.2)
    assert [item for _, item in run(again, 5000)] == out
    # one seed, a higher rate: the datagrams lost at 0.2 are lost at 0.3 too (a ramp)
    more, _ = channel(seed=1, loss=0.3)
    assert set(item for _, item in run(more, 5000)) <= set(out)


def test_delay_is_simulated_time_and_jitter_keeps_the_order():
    ch, _ = channel(delay_ms=50.0)
    assert [(round(t, 3), i) for t, i in run(ch, 3, spacing_s=0.01)] == [
        (0.05, 0),
        (0.06, 1),
        (0.07, 2),
    ]
    ch, _ = channel(seed=3, delay_ms=50.0, jitter_ms=20.0)
    out = run(ch, 400, spacing_s=0.005)
    items = [i for _, i in out]
    assert items == sorted(items) and len(items) == 400  # a queue: nothing overtakes
    delays = np.array([t - i * 0.005 for t, i in out])
    assert delays.min() >= 0.030 - 1e-9 and delays.max() <= 0.070 + 1e-9
    assert delays.std() > 0.005  # it does vary


def test_duplicates_arrive_right_after_the_original():
    ch, stats = channel(seed=2, duplicate=0.3)
    items = [i for _, i in run(ch, 1000)]
    assert len(items) == 1000 + stats["impairment.uplink.duplicated"]
    assert 250 < stats["impairment.uplink.duplicated"] < 350
    assert items == sorted(items)  # a copy follows its original at once


def test_a_reordered_datagram_is_overtaken_by_the_next_one():
    ch, stats = channel(seed=5, reorder=0.2)
    items = [i for _, i in run(ch, 1000)]
    assert sorted(items) == list(range(1000))
    swapped = sum(1 for a, b in zip(items, items[1:], strict=False) if b < a)
    assert swapped == stats["impairment.uplink.reordered"] > 150
    # nothing follows: the held one goes out after REORDER_HOLD_MAX_S
    ch, _ = channel(reorder=1.0)
    out = run(ch, 1, until_s=1.0)
    assert [i for _, i in out] == [0] and out[0][0] == pytest.approx(REORDER_HOLD_MAX_S)


def test_bad_settings_name_the_key():
    with pytest.raises(ConfigError, match=r"impairment\.loss: expected a number in \[0, 1\]"):
        load_scenario("calm", overrides={"impairment": {"loss": 1.5}})
    with pytest.raises(ConfigError, match="impairment.delay_ms"):
        load_scenario("calm", overrides={"impairment": {"delay_ms": -1}})


def test_sitl_options_set_the_impairment_section():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--link-loss", "0.2", "--link-delay-ms", "50", "--link-jitter-ms", "20",
         "--link-duplicate", "0.01", "--link-reorder", "0.02", "--link-outage", "12.5:2"]
    )  # fmt: skip
    section = impairment_overrides(args)["impairment"]
    assert section == {
        "loss": 0.2,
        "delay_ms": 50.0,
        "jitter_ms": 20.0,
        "duplicate": 0.01,
        "reorder": 0.02,
        "outage_start_s": 12.5,
        "outage_s": 2.0,
    }
    cfg = load_scenario("calm", overrides={"impairment": section}).impairment
    assert cfg.active and cfg.outage_s == 2.0
    assert impairment_overrides(parser.parse_args([])) == {}
    with pytest.raises(UserError, match="--link-outage: expected START:SECONDS"):
        impairment_overrides(parser.parse_args(["--link-outage", "12"]))


# -- the plant over real UDP, lockstep ---------------------------------------------------------


def impaired(plant, seed: int = 0, **settings):
    return plant("calm", overrides={"impairment": settings}, seed=seed)


@pytest.mark.timeout(60)
def test_a_delayed_frame_is_waited_for_when_it_arrives_and_a_setpoint_acts_a_round_trip_later(
    plant, client
):
    p = impaired(plant, delay_ms=50.0)
    c = client(p)
    c.run_for(1.0)
    frame = c.next_frame()
    # the plant waits for this frame's ack where the client got it: 50 ms after its stamp
    assert p.sim.time_s == pytest.approx(frame.time_boot_ms / 1000 + 0.05)
    # a TIMESYNC request sent with the ack is handled 50 ms later again: the plant's clock
    # in the answer is the frame's stamp plus the round trip
    ts1 = frame.time_boot_ms * lockstep.NS_PER_MS + 1
    c.send(c.mav.timesync_encode(0, ts1))
    c.ack(frame)
    c.run_frames(10)  # the answer comes down the delayed link while frames are acked
    answer = next(m for m in c.by_type["TIMESYNC"] if m.ts1 == ts1 and m.tc1 != 0)
    assert answer.tc1 == (frame.time_boot_ms + 100) * lockstep.NS_PER_MS
    assert p.stats.get("lockstep_ack_timeouts", 0) == 0


def lossy_run(plant, client, seed: int) -> tuple[dict, list[int], np.ndarray]:
    p = impaired(plant, seed=seed, loss=0.3, delay_ms=20.0, jitter_ms=10.0, duplicate=0.05)
    c = client(p)
    c.run_for(3.0)
    p.stop()
    frames = [m.time_boot_ms for m in c.by_type["ATTITUDE_QUATERNION"]]
    return p.stats, frames, p.truth()


@pytest.mark.timeout(120)
def test_a_lossy_link_costs_no_ack_timeouts_and_a_seed_repeats_it(plant, client):
    stats, frames, truth = lossy_run(plant, client, seed=4)
    assert stats.get("lockstep_ack_timeouts", 0) == 0  # an ack lost with its datagram still counts
    for direction in ("downlink", "uplink"):
        sent = stats[f"impairment.{direction}.datagrams"]
        assert 0.2 < stats[f"impairment.{direction}.lost"] / sent < 0.4
    assert stats["impairment.downlink.duplicated"] > 0
    assert len(frames) != len(set(frames))  # the client saw duplicate frames
    stats_b, frames_b, truth_b = lossy_run(plant, client, seed=4)
    assert frames_b == frames and np.array_equal(truth_b, truth)
    for key in ("impairment.downlink.lost", "impairment.uplink.lost"):
        assert stats_b[key] == stats[key]


@pytest.mark.timeout(60)
def test_an_outage_in_the_config_cuts_the_link_for_its_simulated_seconds(plant, client):
    p = plant("calm", overrides={"impairment": {"outage_start_s": 1.0, "outage_s": 0.5}})
    c = client(p)
    c.run_for(2.0)
    stamps = np.array([m.time_boot_ms for m in c.by_type["ATTITUDE_QUATERNION"]])
    assert not np.any((stamps >= 1000) & (stamps < 1500)), stamps[(stamps >= 980) & (stamps < 1520)]
    assert np.any(stamps >= 1500) and np.any(stamps < 1000)
    assert p.stats["link_cut_tx_dropped"] > 0
    assert p.stats.get("lockstep_ack_timeouts", 0) == 0


def test_an_unimpaired_plant_has_no_stage(plant):
    p = plant("calm")
    assert all(link.stage is None for link in p._out.links)
    assert not any(key.startswith("impairment.") for key in p.stats)
    assert mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION == 31  # the frame the plant tags
