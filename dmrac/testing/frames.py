"""Lockstep for pymavlink clients: ack the plant's frames as the connection reads them.

In lockstep the plant steps to the next frame (an ATTITUDE_QUATERNION) and waits until a
client acks it (``dmrac.protocols.lockstep``). A script written for a free-running
autopilot never does; with a :class:`FrameAcker` on its connection it needs no change:

    conn = mavutil.mavlink_connection(sitl.mavlink_url)
    FrameAcker(conn)            # or sitl.ack_frames(conn), a no-op in the other clocks
    fly(conn)                   # the user's code: recv_match, command_long_send, ...

Each frame the connection receives (through ``recv_match``, ``recv_msg``,
``wait_heartbeat`` ...) is acked at once with a TIMESYNC tick, so simulated time passes
exactly as fast as the script reads: a script waits in simulated time by reading
messages (``time.sleep`` stops nothing and advances nothing). A setpoint the script sends
after reading frame ``T`` takes effect at the next frame, the same instant in every run,
so a seeded run repeats. In the other clocks the plant sends frames but waits for no
ack; an acker there would only add traffic.
"""

from __future__ import annotations

from dmrac.protocols import lockstep


class FrameAcker:
    """Acks the lockstep frames a pymavlink connection receives (see the module docstring).

    ``auto=False`` only records frames; :meth:`ack_latest` then acks the newest one (the
    harness uses that to drive the plant itself).
    """

    def __init__(self, conn, auto: bool = True):
        self.conn = conn
        self.auto = auto
        self.frame_ms: int | None = None  # newest frame seen (its time_boot_ms)
        self.acked_ms = -1
        self.acks_sent = 0
        conn.message_hooks.append(self._on_message)

    def _on_message(self, conn, msg) -> None:
        if msg.get_type() != lockstep.FRAME_MESSAGE:
            return
        frame_ms = int(msg.time_boot_ms)
        if self.frame_ms is None or frame_ms > self.frame_ms:
            self.frame_ms = frame_ms
        if self.auto:
            self.ack_latest()

    def ack_latest(self) -> bool:
        """Ack the newest frame seen unless it is acked already; True if an ack was sent."""
        if self.frame_ms is None or self.frame_ms <= self.acked_ms:
            return False
        self.conn.mav.send(lockstep.tick(self.conn.mav, self.frame_ms))
        self.acked_ms = self.frame_ms
        self.acks_sent += 1
        return True

    def close(self) -> None:
        """Stop acking (the connection stays open)."""
        if self._on_message in self.conn.message_hooks:
            self.conn.message_hooks.remove(self._on_message)
