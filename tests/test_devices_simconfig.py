"""rig.devices.simconfig: the simulator's options and fault grammar, shared by rig.sim and the config loader."""

from __future__ import annotations

import ast
import dataclasses
import doctest
import math

import pytest

import rig.devices.simconfig as simconfig
from rig.devices.simconfig import (
    SIM_AUDIO_BACKENDS,
    SIM_FAULT_MAX_COUNT,
    SIM_FAULT_MAX_DRIFT_PPM,
    SIM_FAULT_MAX_JITTER_MS,
    SIM_FAULT_MAX_TIME_S,
    SIM_FAULTS,
    SIM_KEYS,
    SIM_MAX_FPS,
    SIM_MIN_FPS,
    SIM_NATNET_VERSIONS,
    SIM_SAMPLE_RATES,
    fault_key,
    fault_spec_problem,
)


def test_the_docstring_examples_hold():
    assert doctest.testmod(simconfig, raise_on_error=False).failed == 0


def test_it_imports_only_the_standard_library():
    tree = ast.parse(open(simconfig.__file__).read())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"__future__", "re"}, imported


def test_sim_keys_are_exactly_the_sim_config_fields():
    from rig.sim.rig import SimConfig

    fields = {f.name: f.type for f in dataclasses.fields(SimConfig)}
    assert set(SIM_KEYS) == set(fields)
    for name, want in SIM_KEYS.items():
        annotation = fields[name] if isinstance(fields[name], str) else fields[name].__name__
        assert want.__name__ in annotation, (name, annotation)


def test_the_simulator_takes_exactly_the_shared_values():
    from rig.sim.motive import STREAMABLE, MotiveConfig
    from rig.sim.rig import SimConfig

    assert tuple(str(v) for v in STREAMABLE) == SIM_NATNET_VERSIONS
    for fps in (SIM_MIN_FPS, SIM_MAX_FPS):
        MotiveConfig(fps=fps)
    for fps in (SIM_MIN_FPS - 1, SIM_MAX_FPS + 1):
        with pytest.raises(ValueError, match=r"outside Motive's 30\.\.360 fps"):
            MotiveConfig(fps=fps)
    for rate in SIM_SAMPLE_RATES:
        SimConfig(sample_rate=rate)
    with pytest.raises(ValueError, match="sample rate 96000 is not 44100 or 48000"):
        SimConfig(sample_rate=96_000)
    for version in SIM_NATNET_VERSIONS:
        SimConfig(natnet_version=version)
    for bad in ("99.99", "2.10"):
        with pytest.raises(ValueError):
            SimConfig(natnet_version=bad)
    for backend in SIM_AUDIO_BACKENDS:
        assert SimConfig(audio=backend).audio == backend
    with pytest.raises(ValueError, match="audio backend 'alsa' is not one of jack, inproc, none"):
        SimConfig(audio="alsa")


def test_the_simulators_fault_errors_list_the_shared_forms():
    from rig.sim.faults import FaultPlan, FaultSpecError

    with pytest.raises(FaultSpecError) as err:
        FaultPlan.parse("evil=1")
    assert str(err.value).endswith("Accepted: " + ", ".join(SIM_FAULTS))


@pytest.mark.parametrize(
    "item, split",
    [
        ("loss=0.1", ("loss", "=")),
        ("restart@60", ("restart", "@")),
        ("swap-mics", ("swap-mics", "")),
        ("drift=20ppm@600", ("drift", "=")),
        ("jack-restart@4:2", ("jack-restart", "@")),
        ("a=b@c=d", ("a", "=")),
    ],
)
def test_fault_key_splits_as_the_forms_do(item, split):
    assert fault_key(item) == split


def test_every_form_is_known_and_has_an_example_both_sides_take():
    from rig.sim.faults import FaultPlan

    examples = {"P": "0.5", "N": "3", "X": "2", "T": "5", "D": "1", "[:N]": ":2", "L|R": "L"}
    for form in SIM_FAULTS:
        item = form
        for placeholder in ("[:N]", "L|R", "P", "N", "X", "T", "D"):
            item = item.replace(placeholder, examples[placeholder])
        item = item.replace("mic-dead=0.5", "mic-dead=1").replace("hand-missing=0.5", "hand-missing=1")
        assert fault_spec_problem(item) is None, (form, item)
        FaultPlan.parse(item)


_KNOWN = ", ".join(SIM_FAULTS)


@pytest.mark.parametrize(
    "spec, problem",
    [
        ("", None),
        (" , loss=0.1 ,", None),
        ("loss=2", "fault 'loss=2': probability 2 is not within 0..1"),
        ("loss", f"fault 'loss': 'loss' is not KEY=VALUE, KEY@TIME or a flag (known: {_KNOWN})"),
        ("evil@3", f"fault 'evil@3': unknown fault 'evil' (known: {_KNOWN})"),
        ("burst=0.1", "fault 'burst=0.1': needs a length: burst=P:N"),
        ("stuck@1", "fault 'stuck@1': needs a duration: KEY@T:D"),
        ("stuck@1:0", "fault 'stuck@1:0': duration 0 is not above 0"),
        ("overflow@1:2.5", "fault 'overflow@1:2.5': block count 2.5 is not a whole number"),
        ("jitter=1e308ms", "fault 'jitter=1e308ms': jitter 1e308ms is not within 0..1000ms"),
        ("drift=20ppm@-5", "fault 'drift=20ppm@-5': time -5 is not within 0..86400"),
        ("restart@nan", "fault 'restart@nan': time nan is not within 0..86400"),
        ("mic-dead=Performer2", None),
    ],
)
def test_fault_spec_problems_name_the_item(spec, problem):
    assert fault_spec_problem(spec) == problem


def test_the_limits_are_a_day_a_hundred_thousand_a_second_and_a_thousand_ppm():
    assert (SIM_FAULT_MAX_TIME_S, SIM_FAULT_MAX_COUNT) == (86_400.0, 100_000)
    assert (SIM_FAULT_MAX_JITTER_MS, SIM_FAULT_MAX_DRIFT_PPM) == (1_000.0, 1_000.0)


@pytest.mark.parametrize("spec", ["loss=0.1:2", "mic-dead=3", "hand-missing=1:X", "restart@5:3", "xrun@1:x"])
def test_what_only_the_simulator_refuses(spec):
    """Items the load-time check lets through and the simulator refuses when the rig starts (as before the move)."""
    from rig.sim.faults import FaultPlan, FaultSpecError

    assert fault_spec_problem(spec) is None
    with pytest.raises(FaultSpecError):
        FaultPlan.parse(spec)


def test_no_limit_is_nan():
    assert not any(math.isnan(x) for x in (SIM_MIN_FPS, SIM_MAX_FPS, SIM_FAULT_MAX_TIME_S, SIM_FAULT_MAX_JITTER_MS))
