#!/usr/bin/env bash
# Set up talking-hands-rig on this machine: the system libraries (with apt-get, only if
# missing) and the Python package (editable). `./setup.sh --test` adds the test extras.
#
#   ./setup.sh && python3 -m rig demo            # the main job
#   ./setup.sh --test && python3 -m pytest       # the tests
set -euo pipefail
cd "$(dirname "$0")"

# PortAudio (sounddevice) and a JACK server with the dummy driver: the simulated headsets
# play into it and the audio recorder captures through PortAudio, as from a real interface.
# libltc decodes SMPTE LTC recorded on an audio channel (rig.pulse.ltc, through ctypes).
if ! command -v jackd >/dev/null 2>&1 || ! ldconfig -p | grep -q libportaudio.so.2 || ! ldconfig -p | grep -q libltc.so.11; then
    sudo=""
    if [ "$(id -u)" != 0 ]; then sudo="sudo"; fi
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get update -qq
    $sudo apt-get install -y -qq --no-install-recommends jackd2 libportaudio2 libltc11 >/dev/null
fi

extras=""
if [ "${1:-}" = "--test" ]; then extras="[test]"; fi
python3 -m pip install --quiet --disable-pip-version-check -e ".${extras}"
