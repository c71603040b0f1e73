"""rig.toml: the embedded default, a real-device file, every error with its line, and the TOML round trip."""

from __future__ import annotations

import os

import dataclasses
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.coordinator.config import (
    DEFAULT_SOURCE,
    DEFAULT_TOML,
    SIM_KEYS,
    BusConfig,
    ConfigError,
    CurveConfig,
    DeviceConfig,
    MotiveConfig,
    Rates,
    RigConfig,
    StorageConfig,
    default_config,
    load_config,
    parse_config,
)

REAL = """\
# the lab's rig
[storage]
root = "/data/rig"
session = "S07"

[devices]
mocap = "natnet://10.0.0.5?command_port=1510&multicast=1&local=10.0.0.9"
audio = "sounddevice://OctaMic?hostapi=JACK&channels=1,2,3&sync=3&rate=48000"
pulse = "serial:///dev/ttyACM0?baudrate=115200"

[devices.spare_mic]
url = "sounddevice://Fireface%20UFX?channels=3-4"
kind = "audio"

[rates]
fps = 89.91
sample_rate = 48000
pulse_divider = 3

[motive]
record = true
check_recording_flag = false
take_name_prefix = "lab-"

[bus]
control = "tcp://0.0.0.0:5700"
status = "tcp://10.0.0.9:5701"
recorder_base_port = 5710

[bus.curve]
secret_key_file = "keys/coordinator.key_secret"
authorized_keys_dir = "keys/clients"
"""


def write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------- the default


def test_default_is_the_simulated_rig(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = default_config()
    assert cfg.uses_sim
    assert cfg.source == DEFAULT_SOURCE
    assert cfg.devices == {k: DeviceConfig(kind=k, url="sim://") for k in ("mocap", "audio", "pulse")}
    assert cfg.storage == StorageConfig(root=tmp_path.resolve() / "takes", session="S01")
    assert cfg.rates == Rates(fps=90.0, sample_rate=48000, pulse_divider=1)
    assert cfg.motive == MotiveConfig()
    assert cfg.bus == BusConfig() and cfg.bus.is_loopback
    assert cfg.sim == {"natnet_version": "4.1", "audio": "jack", "faults": "", "seed": 0}
    assert load_config(None) == cfg


def test_default_sim_options_make_a_sim_config():
    from rig.sim.rig import SimConfig  # tests may import the sim; rig.coordinator may not

    options = default_config().sim_options()
    assert options["fps"] == 90.0 and options["sample_rate"] == 48000 and options["pulse_divider"] == 1
    sim = SimConfig(**options)
    assert (sim.natnet_version, sim.audio, sim.fps) == ("4.1", "jack", 90.0)


def test_sim_keys_are_exactly_the_sim_config_fields():
    from rig.sim.rig import SimConfig

    fields = {f.name: f.type for f in dataclasses.fields(SimConfig)}
    assert set(SIM_KEYS) == set(fields)
    for name, want in SIM_KEYS.items():
        annotation = fields[name] if isinstance(fields[name], str) else fields[name].__name__
        assert want.__name__ in annotation, (name, annotation)


def test_default_round_trips_and_is_the_module_text(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = default_config()
    assert parse_config(DEFAULT_TOML, base_dir=tmp_path) == cfg
    assert parse_config(cfg.to_toml(), base_dir="/elsewhere") == cfg


# ---------------------------------------------------------------------------- a real file


def test_a_full_real_device_file(tmp_path):
    cfg = load_config(write(tmp_path, REAL))
    assert not cfg.uses_sim
    assert cfg.source == str(tmp_path / "rig.toml")
    assert cfg.devices == {
        "mocap": DeviceConfig("mocap", "natnet://10.0.0.5?command_port=1510&multicast=1&local=10.0.0.9"),
        "audio": DeviceConfig("audio", "sounddevice://OctaMic?hostapi=JACK&channels=1,2,3&sync=3&rate=48000"),
        "pulse": DeviceConfig("pulse", "serial:///dev/ttyACM0?baudrate=115200"),
        "spare_mic": DeviceConfig("audio", "sounddevice://Fireface%20UFX?channels=3-4"),
    }
    assert list(cfg.devices_of("audio")) == ["audio", "spare_mic"]
    assert cfg.storage == StorageConfig(Path("/data/rig"), "S07")
    assert cfg.rates == Rates(fps=89.91, sample_rate=48000, pulse_divider=3)
    assert cfg.motive == MotiveConfig(record=True, check_recording_flag=False, take_name_prefix="lab-")
    assert cfg.bus.recorder_base_port == 5710 and not cfg.bus.is_loopback
    assert cfg.bus.handoff == "tcp://127.0.0.1:5702"
    base = tmp_path.resolve()
    assert cfg.bus.curve == CurveConfig(base / "keys/coordinator.key_secret", authorized_keys_dir=base / "keys/clients")
    assert cfg.sim == {}
    assert parse_config(cfg.to_toml()) == cfg


def test_relative_root_resolves_against_the_files_directory(tmp_path, monkeypatch):
    (tmp_path / "lab").mkdir()
    path = write(tmp_path / "lab", '[storage]\nroot = "../data/takes"\n[devices]\nmocap = "sim://"\n')
    monkeypatch.chdir("/")
    cfg = load_config(path)
    assert cfg.storage.root == tmp_path.resolve() / "data" / "takes"
    assert cfg.storage.session == "S01"
    # relative to the file, also when the file itself was named relatively
    monkeypatch.chdir(tmp_path)
    assert load_config("lab/rig.toml").storage.root == tmp_path.resolve() / "data" / "takes"


def test_home_is_expanded(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    cfg = parse_config('[storage]\nroot = "~/takes"\n[devices]\nmocap = "sim://"\n', base_dir="/elsewhere")
    assert cfg.storage.root == tmp_path.resolve() / "takes"


def test_sim_devices_take_their_kind_from_role_or_table():
    cfg = parse_config('[devices]\npulse = "sim://"\nleft_mic = { url = "sim://", kind = "audio" }\n')
    assert cfg.devices == {"pulse": DeviceConfig("pulse", "sim://"), "left_mic": DeviceConfig("audio", "sim://")}
    assert cfg.uses_sim
    assert parse_config(cfg.to_toml()) == cfg


def test_sim_options_follow_rates_when_sim_is_silent():
    cfg = parse_config('[devices]\nmocap = "sim://"\n[rates]\nfps = 120\nsample_rate = 44100\n[sim]\nseed = 3\n')
    assert cfg.sim == {"seed": 3}
    assert cfg.sim_options() == {"seed": 3, "fps": 120.0, "sample_rate": 44100, "pulse_divider": 1}


def test_curve_keys_load_from_the_configured_files(tmp_path):
    from rig.bus.curve import generate_keypair, save_keypair

    server, client = generate_keypair(), generate_keypair()
    save_keypair(server, tmp_path / "keys" / "coordinator")
    save_keypair(client, tmp_path / "keys" / "clients" / "audio-pc")
    (tmp_path / "keys" / "clients" / "audio-pc.key_secret").unlink()  # a server keeps only client public keys
    cfg = load_config(write(tmp_path, REAL))
    curve = cfg.bus.curve.server_curve()
    assert curve.keypair == server and curve.allowed_clients == {client.public}
    with pytest.raises(ValueError, match="server_public_key_file"):
        cfg.bus.curve.client_curve()


# ---------------------------------------------------------------------------- errors


def test_syntax_error_carries_its_line(tmp_path):
    path = write(tmp_path, '[storage]\nroot = "takes"\nsession = = "S01"\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.line == 3 and err.value.key is None and err.value.path == str(path)
    assert str(err.value).startswith(f"{path}:3: TOML syntax: ")


def test_syntax_error_at_end_of_document():
    with pytest.raises(ConfigError) as err:
        parse_config('[storage]\nroot = "takes', source="rig.toml")
    assert err.value.line == 2


def test_missing_and_undecodable_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read") as err:
        load_config(tmp_path / "nope.toml")
    assert err.value.line is None and str(err.value).startswith(f"{tmp_path / 'nope.toml'}: cannot read")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(tmp_path / "bin.toml")


DEV = '[devices]\nmocap = "sim://"\n'

ERRORS = [
    # (id, text, line, key, fragment of the message)
    ("unknown section", DEV + "\n[stroage]\nroot = 'x'\n", 4, "stroage", "accepted: storage, devices, rates, motive, bus, sim"),
    ("unknown key", DEV + "[storage]\nsesion = 'S01'\n", 4, "storage.sesion", "unknown key (accepted: root, session)"),
    ("unknown sim key", DEV + "[sim]\nseeed = 1\n", 4, "sim.seeed", "accepted: natnet_version, fps"),
    ("unknown table key", "[devices.left]\nurl = 'sim://'\nkinds = 'audio'\n", 3, "devices.left.kinds", "accepted: url, kind"),
    ("top-level key", "root = 'x'\n" + DEV, 1, "root", "unknown section"),
    ("wrong type float", DEV + "[rates]\n\nfps = '90'\n", 5, "rates.fps", "expected a number, got string '90'"),
    ("wrong type bool", DEV + "[motive]\nrecord = 1\n", 4, "motive.record", "expected a boolean (true or false), got integer 1"),
    ("bool is not int", DEV + "[bus]\nrecorder_base_port = true\n", 4, "bus.recorder_base_port",
     "expected an integer, got boolean"),
    ("wrong type table", "rates = 3\n" + DEV, 1, "rates", "expected a table"),
    ("wrong device type", "[devices]\nmocap = 3\n", 2, "devices.mocap", "expected a device URL string"),
    ("bad natnet URL", "[devices]\n\nmocap = 'natnet://10.0.0.5?comand_port=1510'\n", 3, "devices.mocap",
     "bad NatNet URL: unknown option(s) comand_port"),
    ("bad natnet port", "[devices]\nmocap = 'natnet://h?command_port=x'\n", 2, "devices.mocap", "accepted keys: command_port"),
    ("bad audio URL", "[devices]\nmocap = 'sim://'\naudio = 'sounddevice://OctaMic?channels=1,2&sync=5'\n", 3,
     "devices.audio", "bad audio device URL"),
    ("audio rate vs rates", "[devices]\naudio = 'sounddevice://x?rate=44100'\n[rates]\nsample_rate = 48000\n", 2,
     "devices.audio", "44100 Hz but rates.sample_rate is 48000"),
    ("serial without path", "[devices]\npulse = 'serial://'\n", 2, "devices.pulse", "no device path"),
    ("serial option", "[devices]\npulse = 'serial:///dev/ttyACM0?baud=9600'\n", 2, "devices.pulse", "accepted keys: baudrate"),
    ("unknown scheme", "[devices]\nmocap = 'vicon://host'\n", 2, "devices.mocap", "is not one of natnet://, sounddevice://"),
    ("sim with options", "[devices]\nmocap = 'sim://host?fps=90'\n", 2, "devices.mocap", "set them in [sim]"),
    ("sim without kind", "[devices]\nleft_mic = 'sim://'\n", 2, "devices.left_mic", "takes its kind from its role"),
    ("unknown kind", "[devices]\nleft = { url = 'sim://', kind = 'video' }\n", 2, "devices.left.kind", "unknown device kind"),
    ("kind contradicts URL", "[devices.left]\nurl = 'serial:///dev/x'\nkind = 'audio'\n", 3, "devices.left.kind",
     "serial:// is a pulse device"),
    ("bad session name", DEV + "[storage]\nsession = 'S 01'\n", 4, "storage.session", "invalid session name 'S 01'"),
    ("bad role name", "[devices]\n'left mic' = 'sim://'\n", 2, "devices.left mic", "invalid device role name"),
    ("bad prefix", DEV + "[motive]\ntake_name_prefix = 'a/b'\n", 4, "motive.take_name_prefix", "invalid take name prefix"),
    ("no devices", "[storage]\nroot = 'x'\n", None, "devices", "name at least one device"),
    ("empty devices", "[devices]\n", 1, "devices", "no devices"),
    ("non-loopback bus", DEV + "[bus]\ncontrol = 'tcp://127.0.0.1:5700'\nstatus = 'tcp://*:5701'\n", 5, "bus.status",
     "add a [bus.curve] section"),
    ("curve without clients", DEV + "[bus]\ncontrol = 'tcp://0.0.0.0:5700'\n[bus.curve]\nsecret_key_file = 'k'\n"
     "server_public_key_file = 'p'\n", 5, "bus.curve", "authorized_keys_dir"),
    ("curve without secret", DEV + "[bus.curve]\nauthorized_keys_dir = 'k'\n", 3, "bus.curve", "missing secret_key_file"),
    ("bad endpoint", DEV + "[bus]\ncontrol = 'udp://127.0.0.1:5700'\n", 4, "bus.control", "transport 'udp'"),
    ("same endpoint twice", DEV + "[bus]\nstatus = 'tcp://127.0.0.1:5700'\n", 4, "bus.status", "also bus.control"),
    ("bad port", DEV + "[bus]\nrecorder_base_port = 70000\n", 4, "bus.recorder_base_port", "port number"),
    ("bad rate", DEV + "[rates]\nfps = 0\n", 4, "rates.fps", "from 1 to 1000"),
    ("huge rate", DEV + "[rates]\nfps = 1e308\n", 4, "rates.fps", "got 1e+308"),
    ("tiny rate", DEV + "[rates]\nfps = 1e-300\n", 4, "rates.fps", "from 1 to 1000"),
    ("huge sample rate", DEV + "[rates]\nsample_rate = 100000000000000000\n", 4, "rates.sample_rate", "8000 to 768000 Hz"),
    ("bad divider", DEV + "[rates]\npulse_divider = 0\n", 4, "rates.pulse_divider", "from 1 to 1000"),
    ("huge divider", DEV + "[rates]\npulse_divider = 9223372036854775807\n", 4, "rates.pulse_divider", "from 1 to 1000"),
    ("NUL in root", DEV + "[storage]\nroot = 'a\\u0000b'\n".replace("'", '"'), 4, "storage.root", "NUL character"),
    ("open bracket", "[devices]\nmocap = 'natnet://[::1'\n", 2, "devices.mocap", "Invalid IPv6 URL"),
    ("no host", "[devices]\nmocap = 'natnet://?command_port=1510'\n", 2, "devices.mocap", "names no host"),
    ("huge port", "[devices]\nmocap = 'natnet://127.0.0.1?command_port=999999'\n", 2, "devices.mocap", "not a UDP port"),
    ("bus port", DEV + "[bus]\ncontrol = 'tcp://127.0.0.1:999999'\n", 4, "bus.control", "not a TCP port"),
    ("sim audio", DEV + "[sim]\naudio = 'pulseaudio'\n", 4, "sim.audio", "jack, inproc, none"),
    ("sim type", DEV + "[sim]\nseed = 1.5\n", 4, "sim.seed", "expected an integer, got float"),
    ("sim vs rates", DEV + "[rates]\nfps = 90\n[sim]\nfps = 120\n", 6, "sim.fps", "contradicts rates.fps"),
    ("sim version", DEV + "[sim]\nnatnet_version = 'four'\n", 4, "sim.natnet_version", "NatNet version"),
]


@pytest.mark.parametrize("text, line, key, fragment", [pytest.param(*e[1:], id=e[0]) for e in ERRORS])
def test_every_error_names_file_line_and_key(tmp_path, text, line, key, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    e = err.value
    assert (e.path, e.line, e.key) == (str(path), line, key)
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    assert str(e).startswith(f"{where}{key}: "), str(e)
    assert fragment in str(e), str(e)
    assert isinstance(e, ValueError)


def test_special_files_and_deep_nesting_are_clear_errors(tmp_path):
    for special in ("/dev/zero", "/dev/null", str(tmp_path)):
        with pytest.raises(ConfigError, match="cannot read"):
            load_config(special)  # /dev/zero read without a limit never ends
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        load_config(fifo)  # opening a FIFO with no writer would block
    big = write(tmp_path, "# " + "x" * (1 << 20) + "\n" + DEV)
    with pytest.raises(ConfigError, match="larger than"):
        load_config(big)
    deep = write(tmp_path, DEV + "x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="nested too deep"):
        load_config(deep)


# ---------------------------------------------------------------------------- round trip

NAME = st.from_regex(r"[A-Za-z0-9_-]{1,16}", fullmatch=True)
PREFIX = st.from_regex(r"[A-Za-z0-9_-]{0,10}", fullmatch=True)
NATNET = st.sampled_from(["natnet://10.0.0.5", "natnet://127.0.0.1?command_port=1510&multicast=0&local=127.0.0.1",
                          "natnet://motive:1510?data_port=1511"])  # fmt: skip
AUDIO = st.sampled_from(["sounddevice://", "sounddevice://OctaMic?channels=1-3&sync=3", "sounddevice://hw:1,0?hostapi=ALSA"])
SERIAL = st.sampled_from(["serial:///dev/ttyACM0", "serial:///dev/pts/7?baudrate=9600"])
DEVICE = st.one_of(
    NATNET.map(lambda u: DeviceConfig("mocap", u)),
    AUDIO.map(lambda u: DeviceConfig("audio", u)),
    SERIAL.map(lambda u: DeviceConfig("pulse", u)),
    st.sampled_from(["mocap", "audio", "pulse"]).map(lambda k: DeviceConfig(k, "sim://")),
)
PATH_CHAR = st.characters(blacklist_categories=("Cs",), blacklist_characters="/\x00")  # what a POSIX path component holds
SEGMENT = st.text(PATH_CHAR, min_size=1, max_size=12).filter(lambda s: s not in (".", ".."))
ABS_PATH = st.lists(SEGMENT, min_size=1, max_size=3).map(lambda parts: Path("/nonexistent-rig", *parts))
TOML_SCALAR = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=False), st.text(max_size=20))
EXTRA = st.dictionaries(st.text(max_size=8), st.one_of(TOML_SCALAR, st.lists(st.integers(-5, 5), max_size=3)), max_size=3)
SIM = st.fixed_dictionaries({}, optional={
    "natnet_version": st.sampled_from(["3.1", "4.0", "4.1"]), "multicast": st.booleans(),
    "audio": st.sampled_from(["jack", "inproc", "none"]), "seed": st.integers(-(2**63), 2**63 - 1),
    "faults": st.text(max_size=40), "command_port": st.integers(0, 65535), "jack_server": st.text(max_size=10),
    "pulse_box": st.booleans(), "truth": ABS_PATH.map(str), "extra": EXTRA,
})  # fmt: skip


@st.composite
def rig_configs(draw) -> RigConfig:
    ports = draw(st.lists(st.integers(1, 65535), min_size=3, max_size=3, unique=True))
    curve = draw(st.none() | st.builds(CurveConfig, ABS_PATH, ABS_PATH, st.none() | ABS_PATH))
    return RigConfig(
        devices=draw(st.dictionaries(NAME, DEVICE, min_size=1, max_size=4)),
        storage=StorageConfig(draw(ABS_PATH), draw(NAME)),
        rates=Rates(draw(st.none() | st.floats(1.0, 1000.0)), draw(st.none() | st.integers(8000, 768_000)), draw(st.integers(1, 64))),
        motive=MotiveConfig(draw(st.booleans()), draw(st.booleans()), draw(PREFIX)),
        bus=BusConfig(*(f"tcp://127.0.0.1:{p}" for p in ports), draw(st.none() | st.integers(1, 65535)), curve),
        sim=draw(SIM),
        source="<test>",
    )


@settings(max_examples=200, deadline=None)
@given(rig_configs())
def test_to_toml_round_trips(cfg):
    assert parse_config(cfg.to_toml(), base_dir="/elsewhere") == cfg


def test_round_trip_keeps_relative_paths_meaning(tmp_path):
    cfg = load_config(write(tmp_path, '[storage]\nroot = "t"\n[devices]\nmocap = "sim://"\n[sim]\ntruth = "truth"\n'))
    (tmp_path / "elsewhere").mkdir()
    again = load_config(write(tmp_path / "elsewhere", cfg.to_toml()))
    assert again == cfg and again.sim["truth"] == str(tmp_path.resolve() / "truth")


def test_an_external_simulator_takes_cues_when_the_config_says_so():
    real = '[devices]\nmocap = "natnet://127.0.0.1?command_port=1510"\n'
    cfg = parse_config(real)
    assert not cfg.uses_sim and not cfg.cues_simulator  # real Motive: no SimActivity cues
    cfg = parse_config(real + "[motive]\nsimulator = true\n")
    assert not cfg.uses_sim and cfg.cues_simulator and cfg.motive.simulator
    assert parse_config(cfg.to_toml()) == cfg
    assert default_config().cues_simulator  # sim:// devices always do
    with pytest.raises(ConfigError, match="motive.simulator"):
        parse_config(real + '[motive]\nsimulator = "yes"\n')
