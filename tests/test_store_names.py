"""rig.store.names: name validation and the exclusive take directory."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.store.names import InvalidNameError, TakeExistsError, create_take_dir, validate_name


@pytest.mark.parametrize("name", ["S01", "take_003", "P-07", "a" * 64, "0", "-_-"])
def test_valid(name: str) -> None:
    assert validate_name("take", name) == name


@pytest.mark.parametrize(
    "name",
    ["", "a" * 65, "../x", "..", ".", "a/b", "a\\b", "a b", "Zoë", "ｔａｋｅ", "t\n", "t\x00", "C:", "x.json", "٣"],
)
def test_invalid(name: str) -> None:
    with pytest.raises(InvalidNameError) as exc:
        validate_name("participant", name)
    msg = str(exc.value)
    assert repr(name) in msg and "participant" in msg and "allowed" in msg and "A-Z" not in msg
    assert isinstance(exc.value, ValueError)


def test_invalid_reasons() -> None:
    with pytest.raises(InvalidNameError, match="empty"):
        validate_name("session", "")
    with pytest.raises(InvalidNameError, match="65 characters"):
        validate_name("session", "a" * 65)
    with pytest.raises(InvalidNameError, match="'/'"):
        validate_name("session", "../x")
    with pytest.raises(InvalidNameError, match="str"):
        validate_name("session", 5)  # type: ignore[arg-type]


def test_create_take_dir(tmp_path: Path) -> None:
    take = create_take_dir(tmp_path, "S01", "T001")
    assert take == tmp_path / "S01" / "T001"
    assert sorted(p.name for p in take.iterdir()) == ["audio", "mocap", "pulse"]
    (take / "audio" / "input.rf64").write_bytes(b"data")
    with pytest.raises(TakeExistsError, match="already exists") as exc:
        create_take_dir(tmp_path, "S01", "T001")
    assert isinstance(exc.value, FileExistsError)
    assert (take / "audio" / "input.rf64").read_bytes() == b"data"
    assert create_take_dir(tmp_path, "S01", "T002").is_dir()


def test_create_take_dir_refuses_bad_names_and_missing_root(tmp_path: Path) -> None:
    with pytest.raises(InvalidNameError):
        create_take_dir(tmp_path, "..", "T1")
    with pytest.raises(InvalidNameError):
        create_take_dir(tmp_path, "S1", "../../etc")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError, match="storage root"):
        create_take_dir(tmp_path / "missing", "S1", "T1")
