"""A UART's transmit side in simulated time: what a baud rate carries and what its buffer
holds (pure: no I/O, no clock of its own).

Legend:
  B      baud rate [bit/s]; a byte is 10 bits on the wire (start, 8 data, stop), so the
         line carries r = B / 10 bytes/s
  q(t)   bytes waiting in the transmit buffer at time t [s]; the line drains it at r:
         q(t) = max(0, q(t0) - r (t - t0))
  C      the buffer's size [bytes]
  n      one message's length [bytes]

A message offered at t is dropped whole when q(t) + n > C (PX4's MAVLink module checks a
serial port's free transmit space the same way and drops what does not fit, counting a
buffer overrun); else q(t) += n and its last byte leaves the line at t + q(t) / r. What
is dropped depends only on the messages and their times: in lockstep a run repeats.
"""

from __future__ import annotations

from dataclasses import dataclass

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
#: the transmit buffer of an autopilot's telemetry port [bytes] (PX4's NuttX boards give
#: their TELEM ports 1.5-3 kB; the smaller keeps an overloaded line's delay at 0.26 s at
#: 57600 baud)
DEFAULT_BUFFER_BYTES = 1500


def line_bytes_per_s(baud: int) -> float:
    """r: what a UART at ``baud`` carries [bytes/s]."""
    return baud / BITS_PER_BYTE


@dataclass
class UartTx:
    """The transmit buffer of one serial port; :meth:`offer` each message in time order."""

    baud: int
    buffer_bytes: int = DEFAULT_BUFFER_BYTES
    queued_bytes: float = 0.0  # q at ``at_s``
    at_s: float = 0.0

    def __post_init__(self) -> None:
        if self.baud <= 0 or self.buffer_bytes <= 0:
            raise ValueError(f"a UART needs a positive baud rate and buffer, got {self}")

    @property
    def rate_bytes_per_s(self) -> float:
        return line_bytes_per_s(self.baud)

    def drain(self, t_s: float) -> float:
        """q(t_s) [bytes]; time never runs back (an earlier t_s is taken as now)."""
        if t_s > self.at_s:
            self.queued_bytes = max(
                0.0, self.queued_bytes - self.rate_bytes_per_s * (t_s - self.at_s)
            )
            self.at_s = t_s
        return self.queued_bytes

    def offer(self, n_bytes: int, t_s: float) -> float | None:
        """A message of ``n_bytes`` at ``t_s``: the time its last byte is out [s], or None
        when the buffer has no room for it (dropped)."""
        queued = self.drain(t_s)
        if queued + n_bytes > self.buffer_bytes:
            return None
        self.queued_bytes = queued + n_bytes
        return self.at_s + self.queued_bytes / self.rate_bytes_per_s
