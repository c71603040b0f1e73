"""What the simulated rig accepts: the ``[sim]`` keys of ``rig.toml`` and the values the simulator takes.

The simulator (``rig.sim``) checks its options with these, and the configuration loader
(:mod:`rig.coordinator.config`) checks a ``[sim]`` table with the same, when the file loads::

    >>> from rig.devices.simconfig import SIM_NATNET_VERSIONS, SIM_SAMPLE_RATES, fault_spec_problem
    >>> SIM_NATNET_VERSIONS[-1], SIM_SAMPLE_RATES
    ('4.2', (44100, 48000))
    >>> fault_spec_problem("loss=0.05,restart@60") is None
    True
    >>> fault_spec_problem("loss=2")
    "fault 'loss=2': probability 2 is not within 0..1"

The fault spec is a comma-separated list of items, each ``KEY=VALUE``, ``KEY@TIME`` or a flag
(:data:`SIM_FAULTS` lists the forms; ``rig.sim.faults`` says what each one does). An item is
split by :func:`fault_key`, the rule both the simulator's parser and :func:`fault_spec_problem`
use, and its values must lie within the ``SIM_FAULT_MAX_*`` limits.
"""

from __future__ import annotations

__all__ = [
    "SIM_KEYS",
    "SIM_NATNET_VERSIONS",
    "SIM_MIN_FPS",
    "SIM_MAX_FPS",
    "SIM_SAMPLE_RATES",
    "SIM_AUDIO_BACKENDS",
    "SIM_JACK_PERIODS",
    "SIM_FAULTS",
    "SIM_FAULT_MAX_TIME_S",
    "SIM_FAULT_MAX_COUNT",
    "SIM_FAULT_MAX_JITTER_MS",
    "SIM_FAULT_MAX_DRIFT_PPM",
    "PERFORMER_FAULTS",
    "fault_key",
    "fault_values_problem",
    "fault_spec_problem",
]

#: The ``[sim]`` keys: exactly the fields of ``rig.sim.rig.SimConfig``, with their TOML types.
SIM_KEYS: dict[str, type] = {
    "natnet_version": str,
    "fps": float,
    "multicast": bool,
    "audio": str,
    "sample_rate": int,
    "seed": int,
    "faults": str,
    "truth": str,
    "address": str,
    "command_port": int,
    "data_port": int,
    "multicast_group": str,
    "jack_server": str,
    "jack_period": int,
    "pulse_box": bool,
    "pulse_link": str,
    "pulse_divider": int,
    "sync_channel": bool,
    "ltc": str,
    "ltc_channel": int,
    "extra": dict,
}
#: The NatNet versions the simulated Motive streams (major.minor).
SIM_NATNET_VERSIONS = ("3.0", "3.1", "4.0", "4.1", "4.2")
#: The frame rates the simulated Motive streams at.
SIM_MIN_FPS, SIM_MAX_FPS = 30.0, 360.0
#: The sample rates of the simulated audio interface.
SIM_SAMPLE_RATES = (44_100, 48_000)
#: How the simulated headsets reach a recorder: a JACK server, an in-process stream, or not at all.
SIM_AUDIO_BACKENDS = ("jack", "inproc", "none")
#: JACK periods (frames per callback) a jackd takes: 16 is the smallest any driver runs, 8192 the largest.
SIM_JACK_PERIODS = (16, 8192)

#: The forms of the fault spec's items (``KEY=VALUE``, ``KEY@TIME``, a flag).
SIM_FAULTS = (
    "loss=P",
    "burst=P:N",
    "reorder=P",
    "dup=P",
    "jitter=Xms",
    "truncate=P",
    "restart@T",
    "models@T",
    "overflow@T[:N]",
    "xrun@T",
    "jack-restart@T:D",
    "drift=Xppm@T",
    "pulse-miss=P",
    "pulse-extra=P",
    "serial-noise=P",
    "stuck@T:D",
    "disconnect@T:D",
    "mic-dead=P",
    "hand-missing=P:L|R",
    "swap-mics",
)
#: Limits of a fault's values: times and durations within a day of simulated time, counts (burst
#: length, overflowed blocks) up to 100,000, network jitter up to 1 s, word-clock drift up to
#: 1000 ppm either way.
SIM_FAULT_MAX_TIME_S = 86_400.0
SIM_FAULT_MAX_COUNT = 100_000
SIM_FAULT_MAX_JITTER_MS = 1_000.0
SIM_FAULT_MAX_DRIFT_PPM = 1_000.0
#: Faults whose ``P`` is a performer (1, 2 or an asset name the simulator resolves), not a probability.
PERFORMER_FAULTS = ("mic-dead", "hand-missing")


def fault_key(item: str) -> tuple[str, str]:
    """``(key, form)`` of one fault item: split at ``@`` (``KEY@TIME``), at ``=`` (``KEY=VALUE``), or a flag (``""``).

    An ``@`` after the ``=`` belongs to the value (``drift=20ppm@600``).
    """
    if "@" in item and "=" not in item.split("@")[0]:
        return item.partition("@")[0], "@"
    if "=" in item:
        return item.partition("=")[0], "="
    return item, ""


_KNOWN_FAULTS = {fault_key(form) for form in SIM_FAULTS}


def _number(text: str, what: str, low: float, high: float, unit: str = "", whole: bool = False) -> str | None:
    text = text.strip().removesuffix(unit) if unit else text.strip()
    try:
        value = float(text)
    except ValueError:
        return f"{what} {text!r} is not a number"
    if not low <= value <= high:  # also NaN
        return f"{what} {text}{unit} is not within {low:g}..{high:g}{unit}"
    if whole and value != int(value):
        return f"{what} {text} is not a whole number"
    return None


def _timed_problem(key: str, value: str) -> str | None:
    """What is wrong with the ``T``, ``T:N`` or ``T:D`` of a ``KEY@...`` item."""
    time_ = ("time", 0.0, SIM_FAULT_MAX_TIME_S)
    start, sep, rest = value.partition(":")
    problems = [_number(start, *time_)]
    if key == "overflow" and sep:
        problems.append(_number(rest, "block count", 1, SIM_FAULT_MAX_COUNT, whole=True))
    elif key in ("stuck", "disconnect", "jack-restart"):
        if not sep:
            return "needs a duration: KEY@T:D"
        duration = _number(rest, "duration", 0.0, SIM_FAULT_MAX_TIME_S)
        problems.append(duration or (None if float(rest) > 0 else f"duration {rest.strip()} is not above 0"))
    return next((p for p in problems if p), None)


def fault_values_problem(key: str, form: str, item: str) -> str | None:
    """What is wrong with the values of one known fault item (``None``: nothing), by its ``form`` (:func:`fault_key`).

    Performers are not checked here: the simulator resolves their names when the rig starts.
    """
    if not form:
        return None  # a flag
    value = item.partition(form)[2]
    if form == "@":
        return _timed_problem(key, value)
    if key in PERFORMER_FAULTS:
        return None
    if key == "jitter":
        return _number(value, "jitter", 0.0, SIM_FAULT_MAX_JITTER_MS, "ms")
    if key == "drift":
        rate, sep, onset = value.partition("@")
        drift = _number(rate, "drift", -SIM_FAULT_MAX_DRIFT_PPM, SIM_FAULT_MAX_DRIFT_PPM, "ppm")
        return drift or (_number(onset, "time", 0.0, SIM_FAULT_MAX_TIME_S) if sep else None)
    p, sep, length = value.partition(":")
    if key == "burst" and not sep:
        return "needs a length: burst=P:N"
    probability = _number(p, "probability", 0.0, 1.0)
    return probability or (_number(length, "length", 1, SIM_FAULT_MAX_COUNT, whole=True) if key == "burst" else None)


def fault_spec_problem(spec: str) -> str | None:
    """What is wrong with a fault spec, as ``fault 'ITEM': problem`` (``None``: nothing); blank items are skipped."""
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        key, form = fault_key(item)
        if (key, form) not in _KNOWN_FAULTS:
            what = f"unknown fault {key!r}" if form or "@" in item else f"{item!r} is not KEY=VALUE, KEY@TIME or a flag"
            return f"fault {item!r}: {what} (known: {', '.join(SIM_FAULTS)})"
        problem = fault_values_problem(key, form, item)
        if problem:
            return f"fault {item!r}: {problem}"
    return None
