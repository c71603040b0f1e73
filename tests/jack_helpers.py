"""PortAudio pointed at a test's JACK server (shared by the JACK tests)."""

from __future__ import annotations

import os
from contextlib import contextmanager


@contextmanager
def portaudio_on(server_name: str):
    """sounddevice re-initialised so that PortAudio's JACK host API sees ``server_name``; restored after."""
    import sounddevice as sd

    old = os.environ.get("JACK_DEFAULT_SERVER")
    os.environ["JACK_DEFAULT_SERVER"] = server_name
    sd._terminate()
    sd._initialize()
    try:
        yield sd
    finally:
        sd._terminate()  # PortAudio's JACK client goes before the server does
        if old is None:
            os.environ.pop("JACK_DEFAULT_SERVER", None)
        else:
            os.environ["JACK_DEFAULT_SERVER"] = old
        sd._initialize()


def jack_system_device(sd) -> int:
    """The index of the 'system' device of PortAudio's JACK host API."""
    apis = [i for i, api in enumerate(sd.query_hostapis()) if api["name"] == "JACK Audio Connection Kit"]
    assert apis, f"PortAudio shows no JACK host API: {sd.query_hostapis()}"
    return next(d["index"] for d in sd.query_devices() if d["hostapi"] == apis[0] and d["name"] == "system")
