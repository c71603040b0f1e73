"""Many NatNet frames at once: where their skeletons and labeled markers are (:func:`index_frames`).

Finalize reads a take's frames in bulk: this walks every frame datagram of a record file in
lockstep with numpy, with :func:`rig.natnet.decode.decode_frame`'s checks, and leaves anything
unusual to :func:`rig.natnet.decode.decode`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .decode import HEADER_SIZE
from .layout import as_version, layout_for, tick_offsets
from .messages import LABELED_MARKER_DTYPE, MessageId
from .version import Version

__all__ = ["FrameIndex", "index_frames"]

_BULK_MAX_ITEMS = 64  # items of a section walked in lockstep; a frame with more is left to decode_frame
_BULK_MAX_NAME = 256  # bytes searched for a marker set name's NUL; a longer name is left to decode_frame
_AR4 = np.arange(4)


@dataclass(eq=False)
class FrameIndex:
    """Where the skeletons and labeled markers of many frame datagrams are: :func:`index_frames`.

    Per datagram (n,): ``ok`` (located; the others need :func:`~rig.natnet.decode.decode`), ``frame_number``,
    ``skeleton_count``, ``markers_at`` and ``marker_count`` (``LABELED_MARKER_DTYPE``
    records); per datagram and skeleton slot (n, K): ``skeleton_id``, ``bones_at`` and
    ``bone_count`` (``RIGID_BODY_DTYPE`` records). Positions are offsets into the buffer
    given; values of datagrams that are not ``ok`` mean nothing.
    """

    ok: np.ndarray
    frame_number: np.ndarray
    skeleton_count: np.ndarray
    skeleton_id: np.ndarray
    bones_at: np.ndarray
    bone_count: np.ndarray
    markers_at: np.ndarray
    marker_count: np.ndarray


def index_frames(buf: np.ndarray, starts: np.ndarray, stops: np.ndarray, version: "Version | str") -> FrameIndex:
    """Locate the skeletons and labeled markers of many NAT_FRAMEOFDATA datagrams at once (numpy).

    ::

        idx = index_frames(np.frombuffer(mm, np.uint8), starts, stops, "4.1")
        bones = np.frombuffer(mm, RIGID_BODY_DTYPE, idx.bone_count[i, 0], idx.bones_at[i, 0])  # if idx.ok[i]

    ``buf`` is a uint8 array holding the datagrams (header included) at ``[starts, stops)``.
    The walk is :func:`~rig.natnet.decode.decode_frame`'s, section by section, for all datagrams in lockstep, with
    the same checks, so that for a datagram marked ``ok`` :func:`~rig.natnet.decode.decode` would succeed and give
    these frame numbers, skeleton ids and the records at these places. A datagram is not ``ok``
    when any check fails *or* when it holds what this walk does not follow (a version before
    3.0, force plate or device data, more than 64 items in a section, a marker set name over
    256 bytes): decode those one by one, which says which are malformed and why.
    """
    L = layout_for(as_version(version))
    starts, stops = np.asarray(starts, np.int64), np.asarray(stops, np.int64)
    n = starts.size
    K = 0
    zeros = np.zeros(n, np.int64)

    def i32(pos: np.ndarray, ok: np.ndarray) -> np.ndarray:
        p = np.where(ok, pos, 0)  # every read of an ok datagram is inside it; others read the buffer's start
        return buf[p[:, None] + _AR4].view("<i4").ravel().astype(np.int64) if n else zeros

    ok = np.ones(n, bool) if not L.rigid_body_markers else np.zeros(n, bool)
    ok &= stops - starts >= HEADER_SIZE + 4
    s = np.where(ok, starts, 0)
    ok &= (buf[s] == MessageId.FRAME_OF_DATA) & (buf[s + 1] == 0)
    length = buf[s + 2].astype(np.int64) | (buf[s + 3].astype(np.int64) << 8)
    ok &= (length >= 4) & (length <= stops - starts - HEADER_SIZE)
    end = starts + HEADER_SIZE + length
    frame_number = i32(starts + HEADER_SIZE, ok)
    pos = starts + HEADER_SIZE + 4
    sizes = L.section_sizes

    def head(pos: np.ndarray, item: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nonlocal ok
        if sizes:
            ok &= end - pos >= 8
            count, size = i32(pos, ok), i32(pos + 4, ok)
            ok &= (size >= 0) & (size <= end - pos - 8)
            items, section_end = pos + 8, pos + 8 + size
        else:
            ok &= end - pos >= 4
            count = i32(pos, ok)
            items, section_end = pos + 4, end
        ok &= (count >= 0) & (count * item <= section_end - items)
        return count, items, section_end

    def records_in(p: np.ndarray, section_end: np.ndarray, act: np.ndarray, itemsize: int):
        """decode_frame's count then records, per active datagram: (count, items position); a failure clears ok."""
        nonlocal ok
        ok &= ~act | (section_end - p >= 4)
        act = act & ok
        m = i32(p, act)
        ok &= ~act | ((m >= 0) & (m * itemsize <= section_end - p - 4))
        return m, p + 4

    def lockstep(count: np.ndarray) -> int:
        nonlocal ok
        ok &= count <= _BULK_MAX_ITEMS
        return int(count[ok].max()) if ok.any() else 0

    # marker sets: a name, then positions
    count, p, section_end = head(pos, 5)
    for k in range(lockstep(count)):
        act = ok & (count > k)
        nul = _find_nul(buf, p, section_end, act)
        ok &= ~act | (nul >= 0)
        act &= ok
        m, items = records_in(nul + 1, section_end, act, 12)
        p = np.where(act & ok, items + 12 * m, p)
    pos = section_end if sizes else p
    # legacy (unlabeled) markers, then rigid bodies (3.0+: fixed-size records)
    for item in (12, 38):
        count, items, section_end = head(pos, item)
        pos = section_end if sizes else items + item * count
    skeleton_count = zeros
    skeleton_id = bones_at = bone_count = np.zeros((n, 0), np.int64)
    if L.skeletons:
        skeleton_count, p, section_end = head(pos, 8)
        K = lockstep(skeleton_count)
        skeleton_id, bones_at, bone_count = (np.zeros((n, K), np.int64) for _ in range(3))
        for k in range(K):
            act = ok & (skeleton_count > k)
            ok &= ~act | (section_end - p >= 4)
            act &= ok
            skeleton_id[:, k] = i32(p, act)
            m, items = records_in(p + 4, section_end, act, 38)
            act &= ok
            bones_at[:, k], bone_count[:, k] = items, m
            p = np.where(act, items + 38 * m, p)
        pos = section_end if sizes else p
    if L.assets:
        count, p, section_end = head(pos, 12)
        for k in range(lockstep(count)):
            act = ok & (count > k)
            ok &= ~act | (section_end - p >= 4)
            act &= ok
            m, items = records_in(p + 4, section_end, act, 38)
            act &= ok
            p = np.where(act, items + 38 * m, p)
            m, items = records_in(p, section_end, act, LABELED_MARKER_DTYPE.itemsize)
            act &= ok
            p = np.where(act, items + LABELED_MARKER_DTYPE.itemsize * m, p)
        pos = section_end
    marker_count, markers_at = zeros, zeros
    if L.labeled_markers:
        item = L.labeled_marker_dtype.itemsize
        marker_count, markers_at, section_end = head(pos, item)
        pos = section_end if sizes else markers_at + item * marker_count
    for present in (L.force_plates, L.devices):
        if present:
            count, items, section_end = head(pos, 8)
            ok &= count == 0  # analog data: left to decode_frame
            pos = section_end if sizes else items
    _check_suffix(buf, L, ok, pos, end)
    return FrameIndex(ok, frame_number, skeleton_count, skeleton_id, bones_at, bone_count, markers_at, marker_count)


def _check_suffix(buf: np.ndarray, L, ok: np.ndarray, pos: np.ndarray, end: np.ndarray) -> None:
    """Clear ``ok`` (in place) where the suffix does not end the payload or a tick counter is >= 2**63."""
    tail = L.suffix.size + 4
    left = end - pos
    ok &= (left == tail) | (L.section_sizes & (left > tail))
    for offset in tick_offsets(L):  # the tick counters' high bytes: >= 2**63 is malformed, as decode_frame says
        at = np.where(ok, end - tail + offset + 7, 0)
        ok &= buf[at] < 0x80


def _find_nul(buf: np.ndarray, pos: np.ndarray, stop: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Per active datagram, the first NUL in ``buf[pos:stop]`` within _BULK_MAX_NAME bytes, else -1."""
    out = np.full(pos.size, -1, np.int64)
    idx = np.flatnonzero(act)
    cur, lim = pos[idx], stop[idx]
    for _ in range(_BULK_MAX_NAME):
        inside = cur < lim
        if not inside.all():
            idx, cur, lim = idx[inside], cur[inside], lim[inside]
        if not idx.size:
            break
        zero = buf[cur] == 0
        out[idx[zero]] = cur[zero]
        more = ~zero
        idx, cur, lim = idx[more], cur[more] + 1, lim[more]
    return out
