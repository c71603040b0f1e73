"""A ``rig.toml`` for the simulated rig on ports of its own, for tests that start the whole rig.

``sim_rig_toml(tmp_path, root, "sess")`` writes ``tmp_path/rig.toml``: sim:// devices, loopback
ZMQ endpoints and simulator ports picked free, a multicast group and a JACK server name
unique to this test process (``tag`` keeps two helpers of one process apart); ``extra`` is
appended (e.g. an ``[osc]`` section).
"""

from __future__ import annotations

import os
from pathlib import Path

from natnet_server import free_udp_port


def sim_rig_toml(tmp_path: Path, root: Path, tag: str, *, extra: str = "", session: str = "S01", faults: str = "") -> Path:
    pid = os.getpid()
    group = f"239.255.{110 + sum(map(ord, tag)) % 60}.{10 + pid % 240}"
    path = tmp_path / "rig.toml"
    path.write_text(f"""
[storage]
root = "{root}"
session = "{session}"
[devices]
mocap = "sim://"
audio = "sim://"
pulse = "sim://"
[bus]
control = "tcp://127.0.0.1:{free_udp_port()}"
status = "tcp://127.0.0.1:{free_udp_port()}"
handoff = "tcp://127.0.0.1:{free_udp_port()}"
[sim]
command_port = {free_udp_port()}
data_port = {free_udp_port()}
multicast_group = "{group}"
jack_server = "rig-{tag}-{pid}"
faults = "{faults}"
{extra}
""")
    return path
