"""The serial pulse box's line protocol (version 1): build and parse its NMEA-style lines.

Both sides of the wire use this module: the reader (:mod:`rig.pulse.serial_box`) parses what
a box sends, and the simulated box (:mod:`rig.sim.pulsebox`) builds what it sends.

The box counts the genlock reference pulses and, for each, sends its pulse counter and its
own microsecond clock latched at the edge. ASCII, one message per line, every line
terminated by CR LF, NMEA 0183 style::

    line      = "$" body "*" checksum CR LF
    body      = type *( "," field )            ; printable ASCII, no "$", "*", CR or LF inside
    type      = 3ALPHA                          ; "PLS", "HBT", "VER"
    checksum  = 2HEXDIG                         ; XOR of every byte of body (the bytes
                                                ; strictly between "$" and "*"), upper case
    uint      = "0" / ( %x31-39 *DIGIT )        ; unsigned decimal, < 2**63

    PLS line  = "$PLS," index "," box_us "*" checksum CR LF        ; one per counted edge
    HBT line  = "$HBT," box_us "," count "," status "*" checksum CR LF   ; heartbeat, 1 s
    VER line  = "$VER," device "," firmware "," protocol "*" checksum CR LF  ; at power-up

    index     = uint    ; the box's pulse counter: 0 for the first edge counted after
                        ; power-up, +1 per counted edge (so a box restart resets it)
    box_us    = uint    ; the box's free-running microsecond counter: latched at the edge
                        ; (PLS) or read when the heartbeat is sent (HBT). 64 bits, never wraps.
    count     = uint    ; edges counted since power-up (= the index the next PLS will carry)
    status    = "OK" / "STUCK" / 1*(ALPHA / DIGIT / "_")   ; parsers must accept unknown tokens
    device    = 1*(ALPHA / DIGIT / "_" / "-")
    firmware  = 1*(DIGIT / ".")                   ; e.g. "1.0.0"
    protocol  = uint                              ; this document: 1

Building and parsing one line::

    >>> build_line("PLS", 0, 5011111)
    b'$PLS,0,5011111*4B\\r\\n'
    >>> parse_line(b"$PLS,0,5011111*4B\\r\\n")
    Pulse(index=0, box_us=5011111)
    >>> parse_line(b"\\x8f\\x02$HBT,6000000,90,OK*49\\r\\n")     # noise before the last '$' is skipped
    Heartbeat(box_us=6000000, count=90, status='OK')
    >>> parse_line(b"$PLS,0,5011112*4B\\r\\n")
    Traceback (most recent call last):
    ...
    rig.devices.pulsebox.PulseLineError: checksum: 48 computed, 4B sent: b'$PLS,0,5011112*4B\\r\\n'
    >>> parse_line(build_line("VER", "SIMPULSE", "1.0.0", 1)).as_dict()
    {'type': 'VER', 'device': 'SIMPULSE', 'firmware': '1.0.0', 'protocol': 1}

A reader resynchronises on ``$``: bytes before the last ``$`` of a line are noise. Lines with
a wrong checksum or a bad shape raise :class:`PulseLineError`; a well-formed line of an
unknown type is an :class:`Unknown` message (reserved for later protocol versions).
"""

from __future__ import annotations

import functools
import operator
import re
from dataclasses import dataclass
from typing import Any

from rig.devices.errors import DeviceError

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_LINE",
    "Pulse",
    "Heartbeat",
    "VersionInfo",
    "Unknown",
    "Message",
    "PulseLineError",
    "checksum",
    "build_line",
    "parse_line",
    "parse_framed",
]

PROTOCOL_VERSION = 1
#: Bytes after the ``$`` (and, for a reader, without a LF) past which a line is refused as framing.
MAX_LINE = 1024

_U63 = 1 << 63
_UINT = re.compile(rb"(?:0|[1-9][0-9]*)\Z")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}\Z")
_TYPE = re.compile(rb"[A-Za-z]{3}\Z")
_STATUS = re.compile(rb"[A-Za-z0-9_]+\Z")
_DEVICE = re.compile(rb"[A-Za-z0-9_-]+\Z")
_FIRMWARE = re.compile(rb"[0-9.]+\Z")
_PRINTABLE = re.compile(rb"[\x20-\x7e]*\Z")
# What build_line writes: printable ASCII but "$" and "*" (and "," only between fields).
_BODY = re.compile(r"[A-Za-z]{3}(,[\x20-\x23\x25-\x29\x2b-\x7e]*)*\Z")


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Pulse:
    """``$PLS``: the box counted edge number ``index`` (0 after power-up) at its clock ``box_us``."""

    index: int
    box_us: int

    def as_dict(self) -> dict[str, Any]:
        """``{"type": "PLS", "index", "box_us"}``."""
        return {"type": "PLS", "index": self.index, "box_us": self.box_us}


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """``$HBT``: the box clock now, the edges counted since power-up (the next pulse's index), a status."""

    box_us: int
    count: int
    status: str

    @property
    def stuck(self) -> bool:
        return self.status == "STUCK"

    def as_dict(self) -> dict[str, Any]:
        """``{"type": "HBT", "box_us", "count", "status"}``."""
        return {"type": "HBT", "box_us": self.box_us, "count": self.count, "status": self.status}


@dataclass(frozen=True, slots=True)
class VersionInfo:
    """``$VER``: sent once at every power-up."""

    device: str
    firmware: str
    protocol: int

    def as_dict(self) -> dict[str, Any]:
        """``{"type": "VER", "device", "firmware", "protocol"}``."""
        return {"type": "VER", "device": self.device, "firmware": self.firmware, "protocol": self.protocol}


@dataclass(frozen=True, slots=True)
class Unknown:
    """A well-formed line of a type this protocol version does not define (reserved for later versions)."""

    type: str
    fields: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """``{"type": <the type>, "fields": [...]}``."""
        return {"type": self.type, "fields": list(self.fields)}


Message = Pulse | Heartbeat | VersionInfo | Unknown


class PulseLineError(DeviceError, ValueError):
    """A line that is not a valid pulse-box message.

    ``reason`` says what was wrong: ``"framing"`` (no ``$``, no ``*HH`` at the end),
    ``"checksum"``, ``"encoding"`` (a byte that is not printable ASCII in the body),
    ``"shape"`` (bad type, wrong number of fields) or ``"field"`` (a field that does not
    match its grammar); ``field`` names the field for ``"field"``; ``detail`` says more;
    ``line`` is the line.
    """

    def __init__(self, reason: str, message: str, line: bytes, field: str | None = None):
        self.reason = reason
        self.detail = message
        self.field = field
        self.line = bytes(line)
        shown = self.line if len(self.line) <= 80 else self.line[:77] + b"..."
        super().__init__(f"{reason}: {message}: {shown!r}")


# --------------------------------------------------------------------------- building


def checksum(body: bytes) -> int:
    """The NMEA checksum: XOR of every byte of ``body`` (the bytes between ``$`` and ``*``)."""
    return functools.reduce(operator.xor, body, 0)


def build_line(kind: str, *fields: int | str) -> bytes:
    """One protocol line, checksum and CR LF included; :class:`ValueError` for what no box may send.

    >>> build_line("HBT", 6000000, 90, "OK")
    b'$HBT,6000000,90,OK*49\\r\\n'
    """
    body = ",".join([kind, *map(str, fields)])
    if not _BODY.match(body) or body.count(",") != len(fields):
        raise ValueError(f"not a valid pulse-box message: {kind!r} {fields!r}")
    raw = body.encode("ascii")
    return b"$%s*%02X\r\n" % (raw, checksum(raw))


# --------------------------------------------------------------------------- parsing


def parse_line(line: bytes) -> Message:
    """Parse one line as read (with or without its CR LF) into a message; :class:`PulseLineError` if invalid.

    Bytes before the last ``$`` are serial noise and are skipped (the protocol resynchronises
    on ``$``). The checksum is the XOR of the bytes between ``$`` and ``*``, two hex digits
    (either case accepted). A well-formed line of an unknown type gives :class:`Unknown`.
    """
    if not isinstance(line, bytes | bytearray | memoryview):
        raise TypeError(f"parse_line takes bytes, got {type(line).__name__}")
    return parse_framed(bytes(line))[0]


def parse_framed(line: bytes) -> tuple[Message, int]:
    """Like :func:`parse_line`, for a reader that counts resyncs: (message, noise bytes skipped before the ``$``)."""
    raw = line
    if raw.endswith(b"\n"):
        raw = raw[:-1]
    if raw.endswith(b"\r"):
        raw = raw[:-1]
    start = raw.rfind(b"$")
    if start < 0:
        raise PulseLineError("framing", "no '$' in the line", line)
    body = _checked_body(raw[start + 1 :], line)
    fields = body.split(b",")
    kind, args = fields[0], fields[1:]
    if not _TYPE.match(kind):
        raise PulseLineError("shape", f"message type {kind!r} is not three letters", line)
    if kind == b"PLS":
        return _pulse(args, line), start
    if kind == b"HBT":
        return _heartbeat(args, line), start
    if kind == b"VER":
        return _version(args, line), start
    return Unknown(kind.decode("ascii"), tuple(a.decode("ascii") for a in args)), start


def _checked_body(msg: bytes, line: bytes) -> bytes:
    """The body of ``msg`` (what follows the ``$``) once its framing, encoding and checksum hold."""
    if len(msg) > MAX_LINE:  # before anything that walks the body byte by byte (the checksum)
        raise PulseLineError("framing", f"more than {MAX_LINE} bytes after the '$'", line)
    star = msg.find(b"*")
    if star < 0:
        raise PulseLineError("framing", "no '*' before the checksum", line)
    if not _HEX2.match(msg[star + 1 :]):
        if b"*" in msg[star + 1 :]:
            raise PulseLineError("framing", "more than one '*'", line)
        raise PulseLineError("framing", "the line does not end in '*' and two hex digits", line)
    body = msg[:star]
    if not _PRINTABLE.match(body):
        raise PulseLineError("encoding", "a byte in the body is not printable ASCII", line)
    sent = int(msg[star + 1 :], 16)
    got = checksum(body)
    if got != sent:
        raise PulseLineError("checksum", f"{got:02X} computed, {msg[star + 1 :].decode('ascii')} sent", line)
    return body


def _pulse(args: list[bytes], line: bytes) -> Pulse:
    if len(args) != 2:
        raise PulseLineError("shape", f"PLS takes 2 fields (index, box_us), got {len(args)}", line)
    return Pulse(_uint(args[0], "index", line), _uint(args[1], "box_us", line))


def _heartbeat(args: list[bytes], line: bytes) -> Heartbeat:
    if len(args) != 3:
        raise PulseLineError("shape", f"HBT takes 3 fields (box_us, count, status), got {len(args)}", line)
    box_us, count = _uint(args[0], "box_us", line), _uint(args[1], "count", line)
    return Heartbeat(box_us, count, _token(args[2], _STATUS, "status", line))


def _version(args: list[bytes], line: bytes) -> VersionInfo:
    if len(args) != 3:
        raise PulseLineError("shape", f"VER takes 3 fields (device, firmware, protocol), got {len(args)}", line)
    return VersionInfo(
        _token(args[0], _DEVICE, "device", line),
        _token(args[1], _FIRMWARE, "firmware", line),
        _uint(args[2], "protocol", line),
    )


def _uint(raw: bytes, name: str, line: bytes) -> int:
    if not _UINT.match(raw):
        raise PulseLineError("field", f"{name} is not an unsigned decimal ({raw!r})", line, name)
    v = int(raw)
    if v >= _U63:
        raise PulseLineError("field", f"{name} is out of range (>= 2**63)", line, name)
    return v


def _token(raw: bytes, pattern: re.Pattern, name: str, line: bytes) -> str:
    if not pattern.match(raw):
        raise PulseLineError("field", f"{name} {raw!r} does not match its grammar", line, name)
    return raw.decode("ascii")
