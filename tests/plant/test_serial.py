"""The plant on a serial line: a real pseudo-terminal pair (tests.support.PtyLine), raw
mode, the UART's byte budget emulated in simulated time (dmrac.plant_sitl.uart)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from dmrac.plant_sitl.uart import UartTx, line_bytes_per_s
from dmrac.protocols import lockstep
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.urls import LinkUrl
from tests.support import Client, PtyLine, make_plant

ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
IMU = mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU
POSITION = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
#: what a client of the PX4 personality stops to measure the state streams alone
OTHER_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
)


def test_the_uart_model_carries_baud_over_ten_bytes_a_second_and_drops_what_overflows():
    tx = UartTx(57600, buffer_bytes=1000)
    assert line_bytes_per_s(57600) == 5760.0
    assert tx.offer(576, 0.0) == pytest.approx(0.1)  # its last byte out after 100 ms
    assert tx.offer(400, 0.0) == pytest.approx(976 / 5760)
    assert tx.offer(100, 0.0) is None  # 976 + 100 > 1000: dropped whole
    assert tx.drain(0.1) == pytest.approx(400.0)
    assert tx.offer(600, 0.1) == pytest.approx(0.1 + 1000 / 5760)
    assert tx.drain(1.0) == 0.0
    assert tx.drain(0.5) == 0.0  # time does not run back
    with pytest.raises(ValueError):
        UartTx(0)


def _stream_rates(client, rate_hz: float) -> None:
    """Ask for the state streams at ``rate_hz`` and stop the rest, as the companion does."""
    for msg_id in (ATTITUDE, IMU, POSITION):
        client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
    for msg_id in OTHER_STREAMS:
        client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)


def _frames_over(plant, line: PtyLine, baud: int, rate_hz: float, seconds: float):
    """A lockstep client on the line: asks for the state streams at ``rate_hz``, acks
    frames for ``seconds`` of simulated time; (frames it got, the plant's stats)."""
    client = Client(serial=(line.b, baud))
    try:
        client.wait_heartbeat()
        _stream_rates(client, rate_hz)
        start = client.next_frame().time_boot_ms
        client.run_for(seconds)
        got = [m for m in client.by_type[lockstep.FRAME_MESSAGE] if m.time_boot_ms > start]
        return len({m.time_boot_ms for m in got}), dict(plant.stats)
    finally:
        client.close()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_at_57600_baud_50_hz_streams_overflow_the_line_and_25_hz_fit(plant):
    """The emulation is what makes a pty a 57600 baud line: the state streams at 50 Hz
    (8750 B/s of MAVLink 2) do not fit 5760 B/s, the transmit buffer fills, and from then
    on most frames are dropped (a step's frame goes last, after the messages that took
    the little room the line made since the last step: 6.8 of 50 Hz arrived); at 25 Hz
    (4375 B/s) every frame arrives. Lockstep: the drops repeat exactly."""
    seconds = 4.0
    fast = {"lockstep": {"ack_timeout_s": 0.05}}  # a dropped frame is never acked
    results = {}
    for rate in (50.0, 25.0):
        with PtyLine() as line:
            p = plant(overrides=fast, links=[f"serial://{line.a}:57600"])
            results[rate] = _frames_over(p, line, 57600, rate, seconds)
            p.stop()
    (frames_50, stats_50), (frames_25, stats_25) = results[50.0], results[25.0]
    print(
        f"57600 baud: 50 Hz asked -> {frames_50 / seconds:.1f} Hz received, "
        f"{stats_50['serial_tx_dropped']} messages dropped, line delay up to "
        f"{stats_50['serial_tx_delay_max_ms']:.0f} ms; 25 Hz asked -> {frames_25 / seconds:.1f} "
        f"Hz, {stats_25.get('serial_tx_dropped', 0)} dropped, up to "
        f"{stats_25['serial_tx_delay_max_ms']:.0f} ms"
    )
    assert stats_50["serial_tx_dropped"] > 0
    assert stats_50["lockstep_ack_timeouts"] > 0  # the frames the line dropped
    assert frames_50 < 0.8 * 50.0 * seconds
    assert stats_25.get("serial_tx_dropped", 0) == 0
    assert frames_25 >= 25.0 * seconds - 1
    # what a 25 Hz frame's step puts on the line is out before the next frame
    assert stats_25["serial_tx_delay_max_ms"] < 1000.0 / 25.0 + 200.0  # +: the t = 0 acks


def test_a_frame_split_across_reads_is_parsed_and_garbage_is_counted(plant):
    with PtyLine() as line:
        p = plant(links=[f"serial://{line.a}:921600"])
        client = Client(serial=(line.b, 921600))
        try:
            client.wait_heartbeat()
            mav = client.mav
            frame = mav.command_long_encode(
                1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
            ).pack(mav)
            port = client.conn.port
            port.write(b"\x00\x55garbage")
            port.write(frame[:7])
            time.sleep(0.05)  # the two halves in two reads
            port.write(frame[7:])
            version = client.wait_for("AUTOPILOT_VERSION", timeout=5.0)
        finally:
            client.close()
        assert version is not None
        assert p.stats["serial_rx_bytes"] > len(frame)


def test_the_sitl_command_serves_a_serial_link(tmp_path):
    with PtyLine() as line:
        proc = subprocess.Popen(
            [sys.executable, "-m", "dmrac", "sitl", "--link", f"serial://{line.a}:57600"]
            + ["--scenario", "calm", "--out", str(tmp_path / "sitl")],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            first = proc.stdout.readline()
            assert f"on {line.a} at 57600 baud" in first, first
            client = Client(serial=(line.b, 57600))
            try:
                hb = client.wait_heartbeat(timeout=20.0)
            finally:
                client.close()
            assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        finally:
            proc.terminate()
            proc.wait(10)
    assert proc.returncode == 0


def test_a_serial_device_that_is_not_there_or_not_a_tty_is_refused_by_name(tmp_path):
    from dmrac.errors import UserError

    with pytest.raises(UserError, match="cannot open /nonexistent/tty: No such file"):
        make_plant(links=["serial:///nonexistent/tty:57600"]).start()
    plain = tmp_path / "not-a-tty"
    plain.write_bytes(b"")
    with pytest.raises(UserError, match="is not a serial device"):
        make_plant(links=[f"serial://{plain}:57600"]).start()
    with pytest.raises(UserError, match="12345 is not a baud rate"):
        make_plant(links=[f"serial://{plain}:12345"]).start()
    assert LinkUrl.parse(f"serial://{plain}").baud == 57600  # MAVSDK's default
    assert os.path.exists(plain)
