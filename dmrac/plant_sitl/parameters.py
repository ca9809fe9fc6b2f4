"""The MAVLink parameter protocol over one table of named, typed parameters.

A personality builds the table from its own parameters (PX4's or ArduCopter's names and
types) and what the vehicle model exposes (its gains, the SIM_* uncertainty and wind knobs,
applied live). Names are sorted, so an index names the same parameter for the whole run.

Encodings, as the two autopilots have them:

- ``bytewise`` (PX4, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 parameter
  travels as its four bytes in the float field; a PARAM_SET must carry the parameter's own
  type, else PARAM_ERROR TYPE_MISMATCH; an unknown name or index gets PARAM_ERROR
  DOES_NOT_EXIST.
- ``cast`` (ArduPilot, MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT): every value is the number as a
  float, the type field says what it is stored as; an unknown name, a NaN or an infinite
  value in a PARAM_SET is ignored without an answer.

PARAM_SET is answered with the value now in force, sent to every peer; a value the plant
cannot take (out of its range, an option it does not implement) is answered with the
unchanged one and counted (``rejected_params``).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Literal

from dmrac.errors import ConfigError
from dmrac.plant_sitl.endpoint import Endpoints, Peer
from dmrac.protocols.mavlink import mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT8 = mavlink2.MAV_PARAM_TYPE_INT8
DOES_NOT_EXIST = mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST
TYPE_MISMATCH = 7  # MAV_PARAM_ERROR_TYPE_MISMATCH (common.xml; newer than this pymavlink)
Encoding = Literal["bytewise", "cast"]


@dataclass(frozen=True)
class Param:
    """One parameter: its wire type, and how to read and set it (``set`` validates, raises
    ConfigError or KeyError, and returns the value in force)."""

    name: str
    mav_type: int
    get: Callable[[], float]
    set: Callable[[float], float]

    @property
    def integer(self) -> bool:
        return self.mav_type != REAL32


def int_bits_to_float(value: int) -> float:
    """An INT32 carried bytewise in PARAM_VALUE.param_value."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def float_bits_to_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


def section_params(section, types: dict[str, int] | None = None, integer_type: int = INT32):
    """A personality section's parameters (``px4`` / ``ardupilot`` config), live in a dict
    and validated as the config is; integers get ``types[name]`` or ``integer_type``."""
    values = section.params()
    types = types or {}
    out = []
    for name in values:

        def get(n=name) -> float:
            return values[n]

        def set_(value: float, n=name) -> float:
            values[n] = type(section).check_param(n, value)
            return values[n]

        kind = types.get(name, integer_type) if type(section).is_integer(name) else REAL32
        out.append(Param(name, kind, get, set_))
    return out


def model_params(sim, names: Iterable[str] | None = None, rename: dict[str, str] | None = None):
    """The vehicle model's live parameters as FLOAT params (``names``: only those; ``rename``:
    model name -> name on the wire)."""
    rename = rename or {}
    selected = sorted(sim.params()) if names is None else list(names)
    out = []
    for model_name in selected:

        def get(n=model_name) -> float:
            return float(sim.params()[n])

        def set_(value: float, n=model_name) -> float:
            return float(sim.set_param(n, value))

        out.append(Param(rename.get(model_name, model_name), REAL32, get, set_))
    return out


class ParamTable:
    def __init__(self, params: Iterable[Param], encoding: Encoding, stats: Counter):
        self._params: dict[str, Param] = {}
        for p in params:
            if p.name in self._params:
                raise ValueError(f"parameter {p.name} defined twice")
            if len(p.name) > 16:
                raise ValueError(f"parameter name {p.name!r} longer than MAVLink's 16 characters")
            self._params[p.name] = p
        self._encoding = encoding
        self._stats = stats
        self.names: list[str] = sorted(self._params)
        self._index = {name: i for i, name in enumerate(self.names)}

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def get(self, name: str) -> float:
        return self._params[name].get()

    def set(self, name: str, value: float) -> float:
        """Set ``name``; KeyError if unknown, ConfigError if the plant cannot take it."""
        return self._params[name].set(value)

    def _wire_value(self, p: Param) -> float:
        value = p.get()
        if p.integer and self._encoding == "bytewise":
            return int_bits_to_float(round(value))
        return value

    def value_message(self, mav: mavlink2.MAVLink, name: str):
        p = self._params[name]
        return mav.param_value_encode(
            name.encode(), self._wire_value(p), p.mav_type, len(self.names), self._index[name]
        )

    def handle(self, msg, peer: Peer, out: Endpoints) -> None:
        """Answer one PARAM_* message from ``peer``."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self.names:
                out.send(self.value_message(out.mav, name), peer)
        elif kind == "PARAM_REQUEST_READ":
            name = self._lookup(str(msg.param_id), int(msg.param_index), msg, peer, out)
            if name is not None:
                out.send(self.value_message(out.mav, name), peer)
        elif kind == "PARAM_SET":
            self._param_set(msg, peer, out)

    def _param_set(self, msg, peer: Peer, out: Endpoints) -> None:
        name = self._lookup(str(msg.param_id), -1, msg, peer, out)
        if name is None:
            return
        p = self._params[name]
        raw = float(msg.param_value)
        if self._encoding == "bytewise":
            if int(msg.param_type) != p.mav_type:
                self._stats["rejected_params"] += 1
                self._error(out, peer, msg, name, -1, TYPE_MISMATCH)
                return
            value = float(float_bits_to_int(raw)) if p.integer else raw
        else:
            if not math.isfinite(raw):
                self._stats["rejected_params"] += 1
                return
            value = float(round(raw)) if p.integer else raw
        try:
            p.set(value)
            self._stats["params_set"] += 1
        except (ConfigError, ValueError):
            self._stats["rejected_params"] += 1
        out.send(self.value_message(out.mav, name))

    def _lookup(self, name: str, index: int, msg, peer: Peer, out: Endpoints) -> str | None:
        name = name.rstrip("\x00")
        if index >= 0:
            if index < len(self.names):
                return self.names[index]
        elif name in self._index:
            return name
        self._stats["unknown_params"] += 1
        self._error(out, peer, msg, name if index < 0 else "", index, DOES_NOT_EXIST)
        return None

    def _error(self, out: Endpoints, peer: Peer, msg, name: str, index: int, error: int) -> None:
        """PX4 answers a failed request with PARAM_ERROR; ArduPilot stays silent."""
        if self._encoding != "bytewise":
            return
        reply = out.mav.param_error_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16], index, error
        )
        out.send(reply, peer)
