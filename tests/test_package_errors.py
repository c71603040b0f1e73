"""Each of calibration, features and sessions has one error base, and its errors keep their built-in kinds."""

from __future__ import annotations

import importlib
import inspect
import pickle

import pytest

from calibration.errors import CalibrationError
from features.errors import FeaturesError
from sessions.errors import SessionsError

#: every module of the three packages that defines errors, with the base they must derive from
MODULES = {
    "calibration.audio": CalibrationError, "calibration.latency": CalibrationError,
    "calibration.profile": CalibrationError, "calibration.routine": CalibrationError,
    "features.acoustic": FeaturesError, "features.synthesis": FeaturesError,
    "sessions.journal": SessionsError, "sessions.osc": SessionsError, "sessions.runner": SessionsError,
}
#: the built-in exception each error still is, so that every existing ``except`` still catches it
BUILTIN_KIND = {
    "CalibrationFailed": RuntimeError, "AudioCalibrationError": ValueError, "ClapCheckError": ValueError,
    "ProfileError": ValueError, "FeatureError": ValueError, "SynthesisFormatError": ValueError,
    "SessionError": RuntimeError, "SessionAborted": RuntimeError, "JournalError": ValueError,
    "SessionExistsError": FileExistsError, "OscError": ValueError,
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
    for base in (CalibrationError, FeaturesError, SessionsError):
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
