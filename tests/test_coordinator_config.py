"""rig.toml: the embedded default, a real-device file, every error with its line, and the TOML round trip."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rig.coordinator.config import (
    DEFAULT_SOURCE,
    DEFAULT_TOML,
    MAX_AUDIO_CHANNEL,
    MAX_SEED,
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
from rig.coordinator.config_sim import SIM_CHECKS, SIM_PATHS
from rig.devices.simconfig import SIM_FAULTS, SIM_KEYS, SIM_MAX_FPS, SIM_MIN_FPS, SIM_SAMPLE_RATES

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
    ("unknown key", DEV + "[storage]\nsesion = 'S01'\n", 4, "storage.sesion", "unknown key (accepted: root, session, umask, group)"),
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
    # audio channels: 1-based, at most MAX_AUDIO_CHANNEL (checked before a range like 1-99999999999 is expanded)
    ("channel huge", "[devices]\naudio = 'sounddevice://x?channels=99999999999'\n", 2, "devices.audio",
     ("'sounddevice://x?channels=99999999999': channels: channel 99999999999 is out of range: device inputs are "
      "numbered from 1 to at most 256")),
    ("channel range huge", "[devices]\naudio = 'sounddevice://x?channels=1-99999999999'\n", 2, "devices.audio",
     "channels: channel 99999999999 is out of range"),
    ("channel 257", "[devices]\naudio = 'sounddevice://x?channels=1,257'\n", 2, "devices.audio", "channel 257 is out of range"),
    ("sync channel huge", "[devices]\naudio = 'sounddevice://x?channels=1&sync=1000'\n", 2, "devices.audio",
     "sync: channel 1000 is out of range"),
    ("ltc channel huge", "[devices]\naudio = 'sounddevice://x?channels=1&ltc=999'\n", 2, "devices.audio",
     "ltc: channel 999 is out of range"),
    ("audio rate", "[devices]\naudio = 'sounddevice://x?rate=1'\n", 2, "devices.audio", "rate=1 is not 8000 to 768000 Hz"),
    ("audio blocksize", "[devices]\naudio = 'sounddevice://x?blocksize=9999999'\n", 2, "devices.audio",
     "blocksize=9999999 is more than 65536 frames"),
    ("audio latency", "[devices]\naudio = 'sounddevice://x?latency=1e308'\n", 2, "devices.audio", "latency=1e+308 is more than 10 s"),
    ("baudrate", "[devices]\npulse = 'serial:///dev/ttyACM0?baudrate=99999999999'\n", 2, "devices.pulse",
     "baudrate=99999999999 is not 50 to 4000000 baud"),
    # [sim]: as the simulator judges it, at load time
    ("sim address", DEV + "[sim]\naddress = '0.0.0.0'\n", 4, "sim.address",
     "'0.0.0.0' is not a loopback address: the simulator binds it unauthenticated"),
    ("sim address name", DEV + "[sim]\naddress = 'motive-pc'\n", 4, "sim.address", "not a loopback address"),
    ("sim version unstreamed", DEV + "[sim]\nnatnet_version = '99.99'\n", 4, "sim.natnet_version",
     "NatNet '99.99' is not a version the simulated Motive streams: one of 3.0, 3.1, 4.0, 4.1, 4.2"),
    ("sim version too old", DEV + "[sim]\nnatnet_version = '2.10'\n", 4, "sim.natnet_version", "not a version the simulated"),
    ("sim faults", DEV + "[sim]\nfaults = 'loss=0.1, evil=1'\n", 4, "sim.faults",
     "fault 'evil=1': unknown fault 'evil' (known: loss=P, burst=P:N,"),
    ("sim faults at", DEV + "[sim]\nfaults = 'evil@3'\n", 4, "sim.faults", "unknown fault 'evil' (known: "),
    ("sim faults form", DEV + "[sim]\nfaults = 'loss'\n", 4, "sim.faults",
     "fault 'loss': 'loss' is not KEY=VALUE, KEY@TIME or a flag (known: "),
    ("sim faults flag with value", DEV + "[sim]\nfaults = 'swap-mics=1'\n", 4, "sim.faults", "unknown fault 'swap-mics'"),
    ("sim seed", DEV + "[sim]\nseed = -1\n", 4, "sim.seed", "expected a seed from 0 to 9223372036854775807, got -1"),
    ("sim fps", DEV + "[sim]\nfps = 1000\n", 4, "sim.fps", "from 30 to 360, got 1000.0"),
    ("sim sample rate", DEV + "[sim]\nsample_rate = 96000\n", 4, "sim.sample_rate", "44100 or 48000 Hz, not 96000"),
    ("sim divider", DEV + "[sim]\npulse_divider = 0\n", 4, "sim.pulse_divider", "frames per pulse from 1 to 1000, got 0"),
    ("sim jack period", DEV + "[sim]\njack_period = 99999999\n", 4, "sim.jack_period", "from 16 to 8192"),
    ("sim jack server", DEV + "[sim]\njack_server = '../x y'\n", 4, "sim.jack_server", "is not a JACK server name"),
    ("sim multicast group", DEV + "[sim]\nmulticast_group = '10.0.0.1'\n", 4, "sim.multicast_group",
     "'10.0.0.1' is not an IPv4 multicast group"),
    ("sim port", DEV + "[sim]\ncommand_port = 65536\n", 4, "sim.command_port", "port number 0-65535"),
    ("sim same ports", DEV + "[sim]\ncommand_port = 5000\ndata_port = 5000\n", 5, "sim.data_port", "both 5000"),
    ("sim ltc on the pulse", DEV + "[sim]\nltc = '30'\nltc_channel = 3\n", 5, "sim.ltc_channel", "set sync_channel = false"),
    ("sim follows rates fps", DEV + "[rates]\nfps = 1000\n", 4, "rates.fps",
     "from 30 to 360, got 1000.0 (the sim:// devices follow [rates])"),
    ("sim follows rates sample rate", DEV + "[rates]\nsample_rate = 96000\n", 4, "rates.sample_rate",
     "not 96000 (the sim:// devices follow [rates])"),
    # counts, ports and addresses elsewhere
    ("recorder ports past 65535", DEV + "[bus]\nrecorder_base_port = 65535\n", 4, "bus.recorder_base_port",
     "1 recorder take ports 65535 to 65536, beyond 65535: start at 65534 or lower"),
    ("recorder ports on the bus", DEV + "[bus]\nrecorder_base_port = 5699\n", 4, "bus.recorder_base_port",
     "the recorders' ports 5699 to 5700 include bus.control's (tcp://127.0.0.1:5700)"),
    ("osc sender", DEV + "[osc]\nallowed_senders = ['tablet']\n", 4, "osc.allowed_senders", "'tablet' is not an IP address"),
    ("osc cue port 0", DEV + "[osc]\ncues = ['127.0.0.1:0']\n", 4, "osc.cues", "port 0 is no destination"),
    ("osc too many", DEV + "[osc]\ncues = [" + "'127.0.0.1:9000', " * 65 + "]\n", 4, "osc.cues", "65 entries: at most 64"),
    ("lsl audio", DEV + "[lsl]\naudio = 'loud'\n", 4, "lsl.audio", "'loud': choose full"),
    ("lsl level rate", DEV + "[lsl]\nlevel_hz = 5000\n", 4, "lsl.level_hz", "from 1 to 1000"),
    ("lsl enabled not a bool", DEV + "[lsl]\nenabled = 'yes'\n", 4, "lsl.enabled", "expected a boolean"),
    ("lsl unknown key", DEV + "[lsl]\nstreams = 3\n", 4, "lsl.streams", "unknown"),
    # the hostile campaign's (bench/hostile_campaign.py) values that used to load
    ("natnet local not an IP", "[devices]\nmocap = 'natnet://127.0.0.1?local=999.1.1.1'\n", 2, "devices.mocap",
     "local='999.1.1.1' is not an IP address"),
    ("natnet host too long", "[devices]\nmocap = 'natnet://" + "h" * 300 + "'\n", 2, "devices.mocap", "is not a host name"),
    ("serial path NUL", '[devices]\npulse = "serial:///dev/tty\\u0000x"\n', 2, "devices.pulse", "a NUL character"),
    ("bus endpoint NUL", DEV + '[bus]\ncontrol = "ipc:///tmp/x\\u0000y"\n', 4, "bus.control", "has a NUL character"),
    ("root too long", DEV + "[storage]\nroot = '" + "r" * 5000 + "'\n", 4, "storage.root", "Linux takes at most 4095 bytes"),
    ("root name too long", DEV + "[storage]\nroot = '/tmp/" + "r" * 300 + "'\n", 4, "storage.root", "with a name of 300"),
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
FAULTS = st.sampled_from(["", "loss=0.05", "restart@60,swap-mics", " dup=0.1 , mic-dead=2 ", "overflow@3:2,drift=20ppm@5"])
SIM = st.fixed_dictionaries({}, optional={
    "natnet_version": st.sampled_from(["3.1", "4.0", "4.1"]), "multicast": st.booleans(),
    "audio": st.sampled_from(["jack", "inproc", "none"]), "seed": st.integers(0, MAX_SEED),
    "faults": FAULTS, "command_port": st.integers(0, 65535), "jack_server": st.from_regex(r"[A-Za-z0-9_.-]{1,10}", fullmatch=True),
    "pulse_box": st.booleans(), "truth": ABS_PATH.map(str), "extra": EXTRA,
})  # fmt: skip


@st.composite
def rig_configs(draw) -> RigConfig:
    ports = draw(st.lists(st.integers(1, 65535), min_size=3, max_size=3, unique=True))
    curve = draw(st.none() | st.builds(CurveConfig, ABS_PATH, ABS_PATH, st.none() | ABS_PATH))
    devices = draw(st.dictionaries(NAME, DEVICE, min_size=1, max_size=4))
    base = draw(st.none() | st.integers(1, 65536 - 2 * len(devices)))  # recorder i: base + 2i, base + 2i + 1
    assume(base is None or not any(base <= p < base + 2 * len(devices) for p in ports))
    if any(d.is_sim for d in devices.values()):  # the simulator streams at [rates]: rates it has
        fps, sample_rate = st.floats(SIM_MIN_FPS, SIM_MAX_FPS), st.sampled_from(SIM_SAMPLE_RATES)
    else:
        fps, sample_rate = st.floats(1.0, 1000.0), st.integers(8000, 768_000)
    return RigConfig(
        devices=devices,
        storage=StorageConfig(draw(ABS_PATH), draw(NAME)),
        rates=Rates(draw(st.none() | fps), draw(st.none() | sample_rate), draw(st.integers(1, 64))),
        motive=MotiveConfig(draw(st.booleans()), draw(st.booleans()), draw(PREFIX)),
        bus=BusConfig(*(f"tcp://127.0.0.1:{p}" for p in ports), base, curve),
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


# ---------------------------------------------------------------------------- the simulator's own rules


@pytest.mark.parametrize("spec", ["", "loss=0.05", "restart@60,restart@120", "swap-mics", "overflow@3:2", "drift=20ppm@5",
                                  "mic-dead=Performer2", "hand-missing=1:L", "jack-restart@4:2", "evil=1", "evil@3", "loss",
                                  "swap-mics=1", "restart=5", "loss@5", "jitter=2ms,bogus",
                                  # values out of range (the hostile campaign's), and their edges
                                  "restart@-1", "restart@nan", "restart@0", "restart@86400", "restart@86401",
                                  "jitter=1e308ms", "jitter=1000ms", "jitter=-1ms", "overflow@1:1000000000",
                                  "overflow@1:100000", "overflow@1:0", "overflow@1:2.5", "overflow@2", "burst=0.1:3",
                                  "burst=0.1:2.5", "burst=0.1", "burst=1.5:3", "stuck@1:0", "stuck@1:0.5", "stuck@1",
                                  "disconnect@1:1e9", "drift=2000ppm", "drift=-1000ppm@5", "drift=20ppm@-5",
                                  "loss=nan", "loss=2", "hand-missing=2:R", "mic-dead=1"])  # fmt: skip
def test_fault_names_agree_with_the_simulators_parser(spec):
    from rig.sim.faults import FaultPlan, FaultSpecError

    try:
        FaultPlan.parse(spec)
        simulator_ok = True
    except FaultSpecError:
        simulator_ok = False
    try:
        parse_config(f'{DEV}[sim]\nfaults = "{spec}"\n')
        loader_ok = True
    except ConfigError:
        loader_ok = False
    assert loader_ok == simulator_ok, spec


def test_every_sim_key_is_checked_at_load():
    typed_only = {name for name, kind in SIM_KEYS.items() if kind is bool} | {"extra"}
    ports = {"command_port", "data_port"}
    assert set(SIM_KEYS) == set(SIM_CHECKS) | set(SIM_PATHS) | ports | typed_only


def test_a_loopback_sim_address_loads():
    for address in ("127.0.0.1", "127.0.0.2", "localhost"):
        assert parse_config(f'{DEV}[sim]\naddress = "{address}"\n').sim["address"] == address


def test_bad_values_through_parse_config_name_the_source_line_and_key():
    cases = [
        ('[devices]\n\naudio = "sounddevice://x?channels=1,2&sync=99999999999"\n', ("rig.toml:3: devices.audio: "
         "'sounddevice://x?channels=1,2&sync=99999999999': sync: channel 99999999999 is out of range: device inputs are "
         "numbered from 1 to at most 256")),
        (DEV + '[sim]\nseed = 1\naddress = "0.0.0.0"\n', ("rig.toml:5: sim.address: '0.0.0.0' is not a loopback address: "
         "the simulator binds it unauthenticated and sim:// devices reach it on this host; use 127.0.0.1 (or another "
         "127.x.y.z, or localhost)")),
        (DEV + '[sim]\nnatnet_version = "99.99"\n', ("rig.toml:4: sim.natnet_version: NatNet '99.99' is not a version "
         "the simulated Motive streams: one of 3.0, 3.1, 4.0, 4.1, 4.2")),
        (DEV + '[sim]\nfaults = "evil=1"\n', "rig.toml:4: sim.faults: fault 'evil=1': unknown fault 'evil' (known: "
         + ", ".join(SIM_FAULTS) + ")"),
    ]  # fmt: skip
    for text, message in cases:
        with pytest.raises(ConfigError) as err:
            parse_config(text, source="rig.toml")
        assert str(err.value) == message
    assert MAX_AUDIO_CHANNEL == 256
    cfg = parse_config(f'[devices]\naudio = "sounddevice://x?channels=1-{MAX_AUDIO_CHANNEL}&sync={MAX_AUDIO_CHANNEL}"\n')
    assert cfg.devices["audio"].url.endswith("sync=256")  # the highest channel itself is fine


def test_lsl_round_trips_and_defaults_off(tmp_path):
    from rig.coordinator.config import LslConfig, parse_config

    assert parse_config(DEV).lsl == LslConfig() and not LslConfig().enabled
    cfg = parse_config(DEV + "[lsl]\nenabled = true\naudio = 'full'\nname_prefix = 'lab A'\n")
    assert (cfg.lsl.enabled, cfg.lsl.audio, cfg.lsl.name_prefix, cfg.lsl.level_hz) == (True, "full", "lab A", 100.0)
    assert parse_config(cfg.to_toml()) == cfg
