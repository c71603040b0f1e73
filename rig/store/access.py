"""Who may read participants' data: one policy for recordings, features, exports and profiles.

The voices and the motion of the people recorded are personal data. The rig writes all of it
under one rule, set by one umask-like value (``[storage] umask`` in ``rig.toml``)::

    umask "077" (the default)   files 0600, folders 0700: the recording account only
    umask "027"                 files 0640, folders 0750: also the folder's group, e.g. the
                                lab's analysis accounts on shared storage

and, for the second, ``[storage] group = "NAME"``: the root folder is given that group and the
set-group-ID bit, so that every session, take, profile, feature and export folder made under
it, and every file in them, belongs to that group (the kernel passes both on to new folders).
Other accounts never get access: a umask that leaves a permission for "others" is refused.

Use::

    policy = AccessPolicy.parse("027", group="mocap")       # ValueError with what is wrong
    policy.apply()                   # this process and the recorder processes it starts
    policy.prepare_root(root)        # the group and the set-group-ID bit on the root folder

    AccessPolicy.of_take(take_dir).apply()          # features and exports: as the take they read
    AccessPolicy.of_takes(session_takes).apply()    # a session's: the strictest of its takes

Files written through :func:`tempfile.mkstemp` (always 0600) take the policy's mode with
:func:`match_umask`, so that a feature file is exactly as readable as the take it came from.
"""

from __future__ import annotations

import grp
import logging
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

from rig.store.layout import MANIFEST

__all__ = ["AccessPolicy", "DEFAULT_UMASK", "current_umask", "match_umask"]

log = logging.getLogger(__name__)

DEFAULT_UMASK = 0o077
_OCTAL = re.compile(r"(?:0o)?0?([0-7]{3})\Z")


def current_umask() -> int:
    """This process's umask, read without changing it (``os.umask`` sets it and so races other threads)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o077)  # no /proc: set and put back
    os.umask(mask)
    return mask


def match_umask(fd: int) -> None:
    """Give the open file ``fd`` the mode a file created under the current umask has (0666 & ~umask).

    ``tempfile.mkstemp`` makes its files 0600 whatever the umask; a file written through it and
    renamed into place would otherwise be readable by its owner only, whatever the policy says.
    """
    os.fchmod(fd, 0o666 & ~current_umask())


@dataclass(frozen=True)
class AccessPolicy:
    """A umask (permissions never granted) and, optionally, the group participants' data belongs to."""

    umask: int = DEFAULT_UMASK
    group: str | None = None

    @classmethod
    def parse(cls, umask: str | int = DEFAULT_UMASK, group: str | None = None) -> AccessPolicy:
        """From ``rig.toml``'s text (``"077"``, ``"0o027"``, ``"0027"``) or an int; ValueError says why not."""
        if isinstance(umask, bool) or not isinstance(umask, str | int):
            raise ValueError(f'umask must be three octal digits such as "077" or "027", got {umask!r}')
        if isinstance(umask, str):
            m = _OCTAL.match(umask.strip())
            if m is None:
                raise ValueError(
                    f'umask {umask!r} is not three octal digits such as "077" (owner only) or "027" (and the group)'
                )
            value = int(m.group(1), 8)
        else:
            value = umask
            if not 0 <= value <= 0o777:
                raise ValueError(f"umask {oct(value)} is out of range (000 to 777)")
        if value & 0o007 != 0o007:
            raise ValueError(
                f"umask {value:03o} lets other accounts read or write participants' data; "
                f'use "077" (owner only) or "027" (owner and group)'
            )
        if value & 0o600:
            raise ValueError(f"umask {value:03o} takes read or write access from the recording account itself")
        if group is not None:
            if not isinstance(group, str) or not group:
                raise ValueError(f"group must be a group name, got {group!r}")
            if value & 0o040:
                raise ValueError(
                    f'group {group!r} is named, but umask {value:03o} does not let the group read; use "027"'
                )
        return cls(value, group)

    @property
    def file_mode(self) -> int:
        return 0o666 & ~self.umask

    @property
    def dir_mode(self) -> int:
        return 0o777 & ~self.umask

    def describe(self) -> str:
        who = "owner only" if self.umask & 0o070 == 0o070 else f"owner and group {self.group or '(the folder’s)'}"
        return f"umask {self.umask:03o}: files {self.file_mode:04o}, folders {self.dir_mode:04o} ({who})"

    def gid(self) -> int | None:
        """The group's id, or None when no group is named; LookupError if this machine has no such group."""
        if self.group is None:
            return None
        try:
            return grp.getgrnam(self.group).gr_gid
        except KeyError:
            raise LookupError(f"there is no group {self.group!r} on this machine (see getent group)") from None

    def apply(self) -> None:
        """Set this process's umask (inherited by every process it starts: the recorders)."""
        os.umask(self.umask)

    def prepare_root(self, root: str | os.PathLike[str]) -> None:
        """Make ``root`` (if missing) with the policy's mode; with a group, give it the group and set-group-ID.

        Folders that already exist keep their mode unless this account owns them; an owned
        folder is narrowed (never widened beyond the policy). OSError if the group cannot be set
        (the account is not a member of it).
        """
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        st = root.stat()
        if st.st_uid != os.geteuid():
            log.info("%s belongs to another account: its mode and group are left as they are", root)
            return
        gid = self.gid()
        mode = self.dir_mode
        if gid is not None:
            if st.st_gid != gid:
                os.chown(root, -1, gid)
            mode |= stat.S_ISGID  # new folders and files under it get the group
        os.chmod(root, mode)

    @classmethod
    def of_take(cls, take_dir: str | os.PathLike[str]) -> AccessPolicy:
        """The policy a take was recorded under, from its manifest's mode (derived data matches its source).

        A take whose manifest is readable by the group gives ``027``, else ``077``; the group
        itself follows from the folders (set-group-ID), so it is not named here.
        """
        try:
            mode = (Path(take_dir) / MANIFEST).stat().st_mode
        except OSError:
            return cls()
        return cls(0o027 if mode & stat.S_IRGRP else 0o077)

    @classmethod
    def of_takes(cls, take_dirs: list[Path] | tuple[Path, ...]) -> AccessPolicy:
        """The strictest policy of ``take_dirs`` (a session's features may not be wider than any of its takes)."""
        policies = [cls.of_take(d) for d in take_dirs] or [cls()]
        return max(policies, key=lambda p: bin(p.umask).count("1"))
