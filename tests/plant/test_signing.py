"""The plant with a MAVLink 2 signing key: its telemetry signed per link, and every message
that is unsigned, signed with another key or replayed ignored and counted."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.signing import Signing, frame_link_id, is_signed
from tests.support import Client, free_udp_port

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
REQUEST = mavlink2.MAV_CMD_REQUEST_MESSAGE
VERSION = mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION


def write_key(path, key: bytes | None = None, mode: int = 0o600):
    path.write_bytes(os.urandom(32) if key is None else key)
    os.chmod(path, mode)
    return path


#: wall seconds an answer to a signed command may take (real time, a loaded machine)
ANSWER_TIMEOUT_S = 10.0


class SignedClient(Client):
    """A pymavlink client whose messages are signed with ``signing`` (None: unsigned)."""

    def __init__(self, port: int, signing: Signing | None, **kwargs):
        self.signing = signing
        self.sent: list[bytes] = []
        super().__init__(port, **kwargs)

    def send(self, msg) -> None:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.signing is not None:
            data = self.signing.sign(data, 0)
        self.sent.append(data)
        self.conn.write(data)

    def resend(self, data: bytes) -> None:
        self.conn.write(data)


def _plant_with_key(plant, tmp_path, links=None):
    key = write_key(tmp_path / "plant.key")
    port = free_udp_port()
    links = links or [f"udpin://127.0.0.1:{port}"]
    p = plant(clock="realtime", links=links, overrides={"link": {"signing_key": str(key)}})
    return p, key.read_bytes(), port


def test_a_signing_plant_takes_signed_commands_and_ignores_the_rest(plant, tmp_path):
    p, key, port = _plant_with_key(plant, tmp_path)
    signed = SignedClient(port, Signing(key))
    unsigned = SignedClient(port, None)
    forger = SignedClient(port, Signing(os.urandom(32)))
    try:
        hb = signed.wait_heartbeat()
        assert is_signed(hb.get_msgbuf())  # its telemetry is signed, and verifies
        assert Signing(key).check(hb.get_msgbuf()).accepted
        ack = signed.command(REQUEST, VERSION, timeout=ANSWER_TIMEOUT_S)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        # the unsigned client still hears the plant (its telemetry is no secret) ...
        assert is_signed(unsigned.wait_heartbeat().get_msgbuf())
        # ... but its commands, the forger's and a replay go unanswered
        assert unsigned.command(ARM, 1, timeout=1.0) is None
        assert forger.command(ARM, 1, timeout=1.0) is None
        signed.resend(signed.sent[-1])  # the REQUEST_MESSAGE again, byte for byte
        signed.drain()  # the telemetry of the 2 s it did not read, so the answer finds room
        # a signed command after them is still taken: nothing above moved the stream (the
        # wait is long: an answer is what counts, and a loaded machine answers late)
        again = signed.command(REQUEST, VERSION, timeout=ANSWER_TIMEOUT_S)
        assert again is not None, {k: v for k, v in p.stats.items() if "sign" in k}
    finally:
        for c in (signed, unsigned, forger):
            c.close()
    stats = p.stats
    print({k: v for k, v in stats.items() if k.startswith("signing")})
    assert not p.armed
    assert stats["signing_rejected.unsigned"] >= 1
    assert stats["signing_rejected.bad_signature"] >= 1
    assert stats["signing_rejected.replay"] == 1
    assert stats["signing_rejected_commands"] >= 3
    assert stats["signing_accepted"] >= 2


def test_each_link_signs_with_its_own_link_id(plant, tmp_path):
    ports = [free_udp_port(), free_udp_port()]
    p, key, _ = _plant_with_key(plant, tmp_path, [f"udpin://127.0.0.1:{q}" for q in ports])
    clients = [SignedClient(q, Signing(key)) for q in ports]
    try:
        ids = [frame_link_id(c.wait_heartbeat().get_msgbuf()) for c in clients]
    finally:
        for c in clients:
            c.close()
    assert ids == [0, 1]


def test_sitl_refuses_a_key_file_others_can_read_naming_file_and_mode(tmp_path):
    key = write_key(tmp_path / "open.key", mode=0o644)
    proc = subprocess.run(
        [sys.executable, "-m", "dmrac", "sitl", "--signing-key", str(key), "--duration", "1"]
        + ["--link", f"udpin://127.0.0.1:{free_udp_port()}", "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"signing key {key}: mode 0644" in proc.stderr
    assert f"chmod 600 {key}" in proc.stderr


@pytest.mark.parametrize("value", [3, ["a"]])
def test_the_config_key_is_checked(value):
    from dmrac.errors import ConfigError
    from dmrac.plant_sitl import load_scenario

    with pytest.raises(ConfigError, match="link.signing_key"):
        load_scenario("calm", overrides={"link": {"signing_key": value}})
