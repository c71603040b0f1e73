"""One access policy for participants' data: the umask and group of rig.toml's [storage].

The policy's parsing and refusals, the config keys with file:line, and a real take through
the coordinator and its recorder processes (NatNet multicast, the pulse box on a pty) whose
every folder and file has the policy's mode and group; features and profiles written through
mkstemp follow it too.
"""

from __future__ import annotations

import grp
import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from rig.coordinator.config import ConfigError, load_config, parse_config
from rig.store.access import AccessPolicy, current_umask, match_umask

from test_coordinator_takes import running, write_config


@pytest.fixture
def restore_umask():
    saved = os.umask(0o022)
    os.umask(saved)
    yield
    os.umask(saved)


def _primary_group() -> str:
    return grp.getgrgid(os.getegid()).gr_name


def _lab_group() -> str:
    """A group that is not this account's primary one where the account may give it (root: any,
    else one it is a member of), so that the files' group shows the set-group-ID bit at work."""
    mine = set(os.getgroups()) - {os.getegid()}
    for g in sorted(grp.getgrall(), key=lambda g: g.gr_gid):
        if g.gr_gid != os.getegid() and (os.geteuid() == 0 or g.gr_gid in mine):
            return g.gr_name
    return _primary_group()


def test_parse_accepts_owner_only_and_group_readable():
    assert AccessPolicy.parse().umask == 0o077
    owner = AccessPolicy.parse("077")
    assert (owner.file_mode, owner.dir_mode) == (0o600, 0o700)
    group = AccessPolicy.parse("0o027", group="mocap")
    assert (group.umask, group.file_mode, group.dir_mode, group.group) == (0o027, 0o640, 0o750, "mocap")
    assert AccessPolicy.parse("0027").umask == 0o027


@pytest.mark.parametrize("umask, group, problem", [
    ("022", None, "lets other accounts read"),
    ("000", None, "lets other accounts read"),
    ("677", None, "from the recording account itself"),
    ("27", None, "not three octal digits"),
    ("088", None, "not three octal digits"),
    ("077", "mocap", "does not let the group read"),
    (27, None, "lets other accounts"),
    (True, None, "three octal digits"),
])  # fmt: skip
def test_parse_refuses_what_would_open_or_lock_out(umask, group, problem):
    with pytest.raises(ValueError, match=problem):
        AccessPolicy.parse(umask, group)


def _config(tmp_path: Path, storage: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(f'[storage]\nroot = "takes"\n{storage}\n[devices]\nmocap = "sim://"\n')
    return path


@pytest.mark.parametrize("storage, line, key, problem", [
    ('umask = "022"', 3, "storage.umask", "lets other accounts read"),
    ("umask = 27", 3, "storage.umask", "string of three octal digits"),
    ('umask = "027"\ngroup = "no-such-group-here"', 4, "storage.group", "there is no group 'no-such-group-here'"),
    ('umask = "027"\ngroup = ""', 4, "storage.group", "empty"),
])  # fmt: skip
def test_config_refuses_a_bad_policy_with_file_line_and_key(tmp_path, storage, line, key, problem):
    path = _config(tmp_path, storage)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    text = str(err.value)
    assert text.startswith(f"{path}:{line}: {key}: ") and problem in text, text


def test_config_reads_and_writes_the_policy(tmp_path):
    config = load_config(_config(tmp_path, f'umask = "027"\ngroup = "{_primary_group()}"'))
    assert config.storage.access == AccessPolicy(0o027, _primary_group())
    again = parse_config(config.to_toml())
    assert again.storage.access == config.storage.access
    assert load_config(_config(tmp_path, "")).storage.access == AccessPolicy(0o077)  # owner only unless said


def test_match_umask_gives_mkstemp_files_the_policys_mode(tmp_path, restore_umask):
    import tempfile

    for umask, mode in ((0o027, 0o640), (0o077, 0o600)):
        os.umask(umask)
        assert current_umask() == umask
        fd, name = tempfile.mkstemp(dir=tmp_path)
        match_umask(fd)
        os.close(fd)
        assert stat.S_IMODE(os.stat(name).st_mode) == mode


def test_profiles_follow_the_policy(tmp_path, restore_umask):
    from calibration.profile import ParticipantProfile, ProfileStore

    for umask, mode in ((0o027, 0o640), (0o077, 0o600)):
        os.umask(umask)
        store = ProfileStore(tmp_path / f"root-{umask:o}")
        path = store.save(ParticipantProfile(participant="P01"))
        assert stat.S_IMODE(path.stat().st_mode) == mode


def test_a_take_and_its_derived_data_have_the_policys_mode_and_group(tmp_path, restore_umask):
    group = _lab_group()
    root = tmp_path / "data"
    cfg = write_config(tmp_path / "rig.toml", root)
    cfg.write_text(cfg.read_text().replace('session = "S01"', f'session = "S01"\numask = "027"\ngroup = "{group}"'))
    config = load_config(cfg)
    with running(config) as (coordinator, _sim):
        coordinator.start_take("T001")
        time.sleep(1.0)
        manifest = coordinator.stop_take()
    assert manifest["state"] == "ready", manifest["warnings"]
    gid = grp.getgrnam(group).gr_gid
    root_mode = root.stat().st_mode
    assert root_mode & stat.S_ISGID and stat.S_IMODE(root_mode) & 0o777 == 0o750
    take = root / "S01" / "T001"
    paths = [p for p in take.rglob("*")] + [take, take.parent]
    assert any(p.name == "packets.rec" for p in paths) and any(p.name == "motion.npz" for p in paths)
    for p in paths:
        st = p.stat()
        want = 0o750 if p.is_dir() else 0o640
        assert stat.S_IMODE(st.st_mode) & 0o777 == want, f"{p}: {stat.S_IMODE(st.st_mode):o}"
        assert st.st_gid == gid, p
    # derived data: a session's outputs are as readable as its takes, no more
    os.umask(0o022)
    AccessPolicy.of_takes([take]).apply()
    assert current_umask() == 0o027
    from rig.store.atomic import atomic_file  # what features.extract writes its outputs with

    out = root / "features" / "S01" / "T001.npz"
    out.parent.mkdir(parents=True)
    with atomic_file(out) as f:
        np.savez_compressed(f, x=np.zeros(3))
    assert stat.S_IMODE(out.stat().st_mode) == 0o640 and out.stat().st_gid == gid


def test_the_strictest_take_decides_for_a_session(tmp_path):
    open_take, closed_take = tmp_path / "a", tmp_path / "b"
    for d, mode in ((open_take, 0o640), (closed_take, 0o600)):
        d.mkdir()
        (d / "take.json").write_text("{}")
        os.chmod(d / "take.json", mode)
    assert AccessPolicy.of_take(open_take).umask == 0o027
    assert AccessPolicy.of_takes([open_take, closed_take]).umask == 0o077
