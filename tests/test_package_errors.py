"""Each package has one error base, and its errors keep their built-in kinds (what callers catch)."""

from __future__ import annotations

import importlib
import inspect
import pickle

import pytest

from calibration.errors import CalibrationError
from features.errors import FeaturesError
from rig.audio.errors import AudioError
from rig.devices.errors import DeviceError
from rig.pulse.errors import PulseError
from rig.store.errors import StoreError
from rig.take.errors import TakeError
from sessions.errors import SessionsError

#: every module of the three packages that defines errors, with the base they must derive from
MODULES = {
    "calibration.audio": CalibrationError, "calibration.latency": CalibrationError,
    "calibration.profile": CalibrationError, "calibration.routine": CalibrationError,
    "features.acoustic": FeaturesError, "features.synthesis": FeaturesError, "features.campaign": FeaturesError,
    "sessions.journal": SessionsError, "sessions.osc": SessionsError, "sessions.runner": SessionsError,
    "sessions.protocol_model": SessionsError,
    "rig.store.records": StoreError, "rig.store.audio_file": StoreError, "rig.store.names": StoreError,
    "rig.store.tomlfile": StoreError, "rig.take.errors": TakeError, "rig.take.aligned": TakeError,
    "rig.audio.blocklog": AudioError, "rig.audio.capture": AudioError,
    "rig.pulse.log": PulseError, "rig.pulse.ltc": PulseError, "rig.pulse.timecode": PulseError,
    "rig.devices.url": DeviceError, "rig.devices.pulsebox": DeviceError,
}
#: the built-in exception each error still is, so that every existing ``except`` still catches it
BUILTIN_KIND = {
    "CalibrationFailed": RuntimeError, "AudioCalibrationError": ValueError, "ClapCheckError": ValueError,
    "ProfileError": ValueError, "FeatureError": ValueError, "SynthesisFormatError": ValueError,
    "SessionError": RuntimeError, "SessionAborted": RuntimeError, "JournalError": ValueError,
    "SessionExistsError": FileExistsError, "OscError": ValueError, "ProtocolError": ValueError,
    "RecordFileError": Exception, "AudioFileError": Exception, "InvalidNameError": ValueError,
    "TakeExistsError": FileExistsError, "TomlFileError": ValueError, "TakeError": Exception,
    "TakeNotReadyError": Exception, "BlockLogError": ValueError, "AudioCaptureError": RuntimeError,
    "AudioDeviceNotFoundError": LookupError, "PulseLogError": ValueError, "LtcLibraryError": OSError,
    "TimecodeError": ValueError, "DeviceURLError": ValueError, "DeviceKindError": ValueError,
    "PulseLineError": ValueError, "CampaignError": RuntimeError,
}


def _errors_defined_in(module_name: str) -> dict[str, type]:
    module = importlib.import_module(module_name)
    return {name: obj for name, obj in vars(module).items()
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module_name
            and not name.startswith("_")}  # private control-flow signals are not errors


@pytest.mark.parametrize("module_name", sorted(MODULES))
def test_every_error_derives_from_its_package_base(module_name):
    errors = _errors_defined_in(module_name)
    assert errors, f"{module_name} defines no error class"
    for name, cls in errors.items():
        assert issubclass(cls, MODULES[module_name]), f"{module_name}.{name} is not a {MODULES[module_name].__name__}"
        assert name in BUILTIN_KIND, f"{module_name}.{name}: say which built-in kind it is"


def test_errors_keep_their_builtin_kind():
    found = {}
    for module_name in MODULES:
        found |= _errors_defined_in(module_name)
    assert set(found) == set(BUILTIN_KIND)
    for name, kind in BUILTIN_KIND.items():
        assert issubclass(found[name], kind), f"{name} is no longer a {kind.__name__}"


def test_the_bases_are_plain_exceptions():
    for base in (CalibrationError, FeaturesError, SessionsError, StoreError, TakeError, AudioError, PulseError, DeviceError):
        assert base.__bases__ == (Exception,)


def test_errors_survive_pickling_with_their_fields():
    from calibration.latency import ClapCheckError
    from calibration.routine import CalibrationFailed
    from sessions.journal import SessionExistsError

    failed = pickle.loads(pickle.dumps(CalibrationFailed("clap", "no claps", "clap louder")))
    assert (failed.step, failed.problem, failed.what_to_redo) == ("clap", "no claps", "clap louder")
    assert isinstance(failed, CalibrationError)
    clap = ClapCheckError("no sync map", "finalize the take")
    assert (str(clap), clap.what_to_redo) == ("no sync map", "finalize the take")
    exists = pickle.loads(pickle.dumps(SessionExistsError("S01 has a journal")))
    assert isinstance(exists, FileExistsError) and isinstance(exists, SessionsError)
