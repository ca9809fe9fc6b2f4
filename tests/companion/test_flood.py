"""A stranger floods the companion's port at 10 k datagrams/s through a real-time hover
(dmrac/bench/flood.py: plant, companion and flooder as three processes over real UDP): the
companion keeps flying the autopilot it chose, steps every frame of the fly phase, counts
the flood as foreign and sends the stranger nothing. Counts only (the control period's
wall-clock figures are the benchmark's, docs/benchmarks.md)."""

from __future__ import annotations

import pytest

from dmrac.bench.flood import FLOOD_HZ, hover

#: fly-phase seconds: enough frames to step, short for CI (the flight is real time)
HOVER_S = 3.0


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_under_a_10k_flood_the_companion_steps_every_frame_and_answers_no_stranger(tmp_path):
    flight = hover(HOVER_S, FLOOD_HZ, tmp_path)
    s, flood = flight.summary, flight.flood
    print(
        f"flood: {flood.sent} sent in {flood.wall_s:.1f} s, {flood.received} answered; "
        f"link {s['link']}; fly-phase steps {len(flight.step_t_s)}"
    )
    assert s["outcome"] == "completed"
    assert s["autopilot"] == "px4"  # the plant it chose, not the stranger's heartbeat
    # the flood ran through the flight and reached the companion's socket, every datagram
    # of it dropped as foreign unread (fewer than sent: the socket's buffer drops some)
    assert flood.sent > 10 * len(flight.step_t_s)
    assert 1000 < s["link"]["foreign_datagrams"] <= flood.sent
    assert flood.received == 0  # setpoints, heartbeats: to the chosen autopilot alone
    # the loop stepped every frame of the fly phase, in order, none twice
    frames = round(HOVER_S / flight.frame_period_s)
    assert len(flight.step_t_s) >= frames
    assert flight.frames_missed == 0
    assert s["link"]["stale_frames"] == 0
    # and before it, from the first frame: no gap longer than one frame (telemetry time)
    assert s["link"]["longest_frame_gap_s"] == pytest.approx(flight.frame_period_s)
