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
packages=""
if ! command -v jackd >/dev/null 2>&1 || ! ldconfig -p | grep -q libportaudio.so.2 || ! ldconfig -p | grep -q libltc.so.11; then
    packages="jackd2 libportaudio2 libltc11"
fi
# The tests read the exports back with independent tools: ffprobe (Debian's ffmpeg) for the WAVs,
# headless Chromium for the take reports.
if [ "${1:-}" = "--test" ] && ! command -v ffprobe >/dev/null 2>&1; then
    packages="$packages ffmpeg"
fi
if [ "${1:-}" = "--test" ] && ! command -v chromium >/dev/null 2>&1; then
    packages="$packages chromium"
fi
if [ -n "$packages" ]; then
    sudo=""
    if [ "$(id -u)" != 0 ]; then sudo="sudo"; fi
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get update -qq
    # shellcheck disable=SC2086 # a list of package names
    $sudo apt-get install -y -qq --no-install-recommends $packages >/dev/null
fi

extras=""
if [ "${1:-}" = "--test" ]; then extras="[test]"; fi
python3 -m pip install --quiet --disable-pip-version-check -e ".${extras}"
