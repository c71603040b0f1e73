"""Synthesis-ready data: one ``.npz`` per take and performer for finger-motion synthesis (paper §4–5).

::

    from rig.take.aligned import open_aligned
    from features.synthesis import write_synthesis, load_synthesis

    take = open_aligned("takes/S01/conversation1-talk-pair")
    summary = write_synthesis(take, "P01", "out/")            # out/conversation1-talk-pair-P01.npz
    data = load_synthesis(summary["path"])                     # validated; SynthesisFormatError if not
    x, names = data.inputs(), data.input_names                 # (n, k) observed inputs, float32
    y = data["finger_quat"][data["mask"]]                      # targets where a wrist is above the pelvis

The model learns ``p(r_t | r_<t, y_≤t)``: ``r`` the finger joint rotations, ``y`` the observed
upper-body joint angles and angular velocities, the wrists' transforms relative to the root
and two acoustic features (loudness, alpha ratio). Training uses only frames where a wrist is
above the pelvis (§5). The IK loss (§4.1) chains the predicted finger rotations with the
calibrated bone offsets from the wrist to each fingertip and compares the fingertip positions:
everything it needs is in the file (``fk_*``, ``chains``, ``fingertip_position``), so
``FK(finger_quat) == fingertip_position`` exactly.

Layout (``n`` frames, ``J`` = 12 upper-body joints, ``A`` acoustic columns (2, or 0 without
audio), ``K`` = B + 10 FK nodes: the skeleton's B bones then the 10 fingertips)

=======================  ==============  =======  ======  ==============================================================
key                      shape           dtype    units   meaning
=======================  ==============  =======  ======  ==============================================================
``format``               ()              str              ``"talking-hands-synthesis/1"``
``session``, ``take``    ()              str              where the data came from
``participant``          ()              str              who (the cast's participant; the asset if none)
``asset``                ()              str              Motive's skeleton asset
``fps``                  ()              float64  Hz      the mocap rate
``frame_number``         (n,)            int64            Motive's frame numbers
``rows``                 (n,)            int64            rows of the take's sync map (-1: not mapped)
``times``                (n,)            float64  s       genlock time of each frame (mid-exposure)
``contiguous``           (n,)            bool             frame k follows k-1 without a gap (sequence models cut here)
``joint_names``          (J,)            str              ``Ab Chest Neck Head``, per side ``Shoulder UArm FArm Hand``
``joint_rotvec``         (n, J, 3)       float32  rad     local rotation of each joint, rotation vector (parent frame)
``joint_angvel``         (n, J, 3)       float32  rad/s   angular velocity (parent frame), never across a gap
``wrist_names``          (2,)            str              ``LHand RHand``
``wrist_position``       (n, 2, 3)       float32  m       each wrist joint in the Hip bone's frame
``wrist_quat``           (n, 2, 4)       float32          each hand's rotation in the Hip's frame (x, y, z, w)
``wrist_rot6d``          (n, 2, 6)       float32          the same as 6D (the rotation matrix's first two columns)
``acoustic_names``       (A,)            str              ``loudness alpha_ratio`` (empty: the take has no audio)
``acoustic``             (n, A)          float32  (1)     loudness (eGeMAPS-style, sone-like) and alpha ratio (dB)
``input_names``          (k,)            str              the columns of ``inputs``
``inputs``               (n, k)          float32          the observed inputs flattened: joint_rotvec, joint_angvel,
                                                          wrist_position, wrist_rot6d, acoustic (in that order)
``finger_names``         (30,)           str              ``LThumb1 … LPinky3 RThumb1 … RPinky3``
``finger_quat``          (n, 30, 4)      float32          target: local rotation of each finger joint (x, y, z, w),
                                                          sign-continuous in time
``finger_rot6d``         (n, 30, 6)      float32          the same targets as 6D
``fingertip_position``   (n, 10, 3)      float32  m       each fingertip in its wrist's frame: FK of ``finger_quat``
``wrist_above_pelvis``   (n,)            bool             either wrist joint higher (Y) than the Hip joint
``valid``                (n,)            bool             every input and target finite (tracked; audio where expected)
``mask``                 (n,)            bool             ``wrist_above_pelvis & valid``: the frames to train on
``fk_names``             (K,)            str              the skeleton's bones, then ``LThumbTip … RPinkyTip``
``fk_parents``           (K,)            int64            parent of each FK node (-1: the root)
``fk_offsets``           (K, 3)          float64  m       each node's joint in its parent's frame (calibrated)
``fk_offset_source``     (K,)            str              ``profile`` | ``take`` (measured in the take) | ``ratio``
``chain_names``          (10,)           str              ``LThumb … RPinky``
``chains``               (10, 5)         int64            FK node indices: wrist, joint 1, 2, 3, tip of each finger
``finger_fk_index``      (30,)           int64            the FK node of each ``finger_names`` entry
=======================  ==============  =======  ======  ==============================================================

(1) the units of :mod:`features.acoustic`: loudness as openSMILE's ``Loudness_sma3``, alpha
ratio ``10·log10(E[1–5 kHz] / E[0–1 kHz])`` in dB.

IK loss from the file: for chain ``c = chains[i]``, start at the wrist with ``p = 0``, ``q = 1``;
for each later node ``j`` of the chain: ``p += q ⊗ fk_offsets[j]``, then (for a joint, not the tip)
``q = q ⊗ r[j]`` with the predicted rotation ``r`` of that joint (``finger_fk_index`` maps the
targets to nodes); ``p`` at the tip is compared with ``fingertip_position[:, i]``.
(:func:`chain_fingertips` does exactly this in numpy.)

No audio: a take without audio (or ``acoustic=False``) still writes the file, with ``A = 0``
acoustic columns, and :func:`write_synthesis` warns (log and the returned ``warnings``). Where
the take has audio but a frame has none (outside the recording, a gap), the acoustic values
are NaN and ``valid`` is false there.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from rig.devices.skeleton import FINGERS
from rig.store.access import match_umask

from .errors import FeaturesError
from .motion import TIP_NAMES, MotionFeatures, motion_features
from .quaternions import qmul, qnormalize, qrot, quat_to_6d

__all__ = [
    "FORMAT",
    "LAYOUT",
    "SynthesisData",
    "SynthesisFormatError",
    "acoustic_columns",
    "chain_fingertips",
    "load_synthesis",
    "synthesis_arrays",
    "write_synthesis",
]

log = logging.getLogger(__name__)

FORMAT = "talking-hands-synthesis/1"
ACOUSTIC_INPUTS = ("loudness", "alpha_ratio")

#: key -> (shape, dtype kind): the symbols n, J, A, k, K are checked for consistency; str is a unicode array.
LAYOUT: dict[str, tuple[tuple, str]] = {
    "format": ((), "str"),
    "session": ((), "str"),
    "take": ((), "str"),
    "participant": ((), "str"),
    "asset": ((), "str"),
    "fps": ((), "float64"),
    "frame_number": (("n",), "int64"),
    "rows": (("n",), "int64"),
    "times": (("n",), "float64"),
    "contiguous": (("n",), "bool"),
    "joint_names": (("J",), "str"),
    "joint_rotvec": (("n", "J", 3), "float32"),
    "joint_angvel": (("n", "J", 3), "float32"),
    "wrist_names": ((2,), "str"),
    "wrist_position": (("n", 2, 3), "float32"),
    "wrist_quat": (("n", 2, 4), "float32"),
    "wrist_rot6d": (("n", 2, 6), "float32"),
    "acoustic_names": (("A",), "str"),
    "acoustic": (("n", "A"), "float32"),
    "input_names": (("k",), "str"),
    "inputs": (("n", "k"), "float32"),
    "finger_names": ((30,), "str"),
    "finger_quat": (("n", 30, 4), "float32"),
    "finger_rot6d": (("n", 30, 6), "float32"),
    "fingertip_position": (("n", 10, 3), "float32"),
    "wrist_above_pelvis": (("n",), "bool"),
    "valid": (("n",), "bool"),
    "mask": (("n",), "bool"),
    "fk_names": (("K",), "str"),
    "fk_parents": (("K",), "int64"),
    "fk_offsets": (("K", 3), "float64"),
    "fk_offset_source": (("K",), "str"),
    "chain_names": ((10,), "str"),
    "chains": ((10, 5), "int64"),
    "finger_fk_index": ((30,), "int64"),
}


class SynthesisFormatError(FeaturesError, ValueError):
    """A synthesis file that does not follow the layout; the message names the key."""


# --------------------------------------------------------------------------- acoustic inputs


def acoustic_columns(
    take: Any, who: str, rows: np.ndarray, acoustic: Any = None, names: tuple[str, ...] = ACOUSTIC_INPUTS
) -> tuple[list[str], np.ndarray, list[str]]:
    """``(names, values (n, A), warnings)``: acoustic features at the frames' sync-map ``rows``.

    ``acoustic``: an :class:`features.acoustic.AcousticFeatures` (or anything indexable by
    name giving a column over every sync-map row); ``None`` computes it when the take has
    audio; ``False`` leaves the acoustic columns out. No audio, or no acoustic module:
    no columns and a warning.
    """
    rows = np.asarray(rows, np.int64)
    warnings: list[str] = []
    if acoustic is False:
        return [], np.zeros((len(rows), 0)), ["acoustic features left out (acoustic=False)"]
    if acoustic is None:
        if not getattr(take, "has_audio", False):
            return [], np.zeros((len(rows), 0)), [f"{take.path}: the take has no audio: no acoustic columns"]
        try:
            from .acoustic import acoustic_features
        except ImportError as exc:
            return [], np.zeros((len(rows), 0)), [f"features.acoustic is not available ({exc}): no acoustic columns"]
        acoustic = acoustic_features(take, who)
    cols = []
    for name in names:
        try:
            column = np.asarray(acoustic[name], float)
        except (KeyError, IndexError, ValueError) as exc:
            raise KeyError(f"the acoustic features have no {name!r} column ({exc})") from None
        out = np.full(len(rows), np.nan)
        ok = (rows >= 0) & (rows < len(column))
        out[ok] = column[rows[ok]]
        cols.append(out)
    values = np.stack(cols, axis=1) if cols else np.zeros((len(rows), 0))
    missing = int(np.sum(~np.all(np.isfinite(values), axis=1)))
    if missing:
        warnings.append(f"{who}: {missing} of {len(rows)} frames have no acoustic values (NaN; not valid for training)")
    return list(names), values, warnings


# --------------------------------------------------------------------------- arrays


def _fk_tables(mf: MotionFeatures) -> dict[str, np.ndarray]:
    B = len(mf.bone_names)
    index = {b: i for i, b in enumerate(mf.bone_names)}
    fk_names = list(mf.bone_names) + list(TIP_NAMES)
    parents = np.concatenate([mf.parents, [index[f"{t[0]}{t[1:-3]}3"] for t in TIP_NAMES]]).astype(np.int64)
    offsets = np.concatenate([mf.offsets, mf.tip_offsets]).astype(np.float64)
    source = list(mf.offset_source) + list(mf.tip_source)
    chains = np.array(
        [
            [
                index[f"{s}Hand"],
                index[f"{s}{f}1"],
                index[f"{s}{f}2"],
                index[f"{s}{f}3"],
                B + TIP_NAMES.index(f"{s}{f}Tip"),
            ]
            for s in "LR"
            for f in FINGERS
        ],
        np.int64,
    )
    return {
        "fk_names": np.array(fk_names),
        "fk_parents": parents,
        "fk_offsets": offsets,
        "fk_offset_source": np.array(source),
        "chain_names": np.array([f"{s}{f}" for s in "LR" for f in FINGERS]),
        "chains": chains,
        "finger_fk_index": np.array([index[b] for b in mf.finger_names], np.int64),
    }


def chain_fingertips(
    finger_quat: np.ndarray, fk_offsets: np.ndarray, chains: np.ndarray, finger_fk_index: np.ndarray
) -> np.ndarray:
    """Fingertip positions (…, 10, 3) in each wrist's frame from finger rotations (…, 30, 4): the IK loss's FK."""
    q_of = {int(node): i for i, node in enumerate(finger_fk_index)}
    fq = np.asarray(finger_quat, float)
    out = np.empty(fq.shape[:-2] + (len(chains), 3))
    for c, chain in enumerate(chains):
        p = np.zeros(fq.shape[:-2] + (3,))
        q = np.zeros(fq.shape[:-2] + (4,))
        q[..., 3] = 1.0
        for node in chain[1:]:
            p = p + qrot(q, fk_offsets[node])
            if int(node) in q_of:
                q = qmul(q, fq[..., q_of[int(node)], :])
        out[..., c, :] = p
    return out


def synthesis_arrays(
    take: Any, who: str, *, profile: Any = None, acoustic: Any = None, motion: MotionFeatures | None = None
) -> tuple[dict[str, np.ndarray], list[str]]:
    """The arrays of the layout (module docstring) and the warnings; :func:`write_synthesis` saves them."""
    mf = motion if motion is not None else motion_features(take, who, profile=profile)
    warnings = list(mf.warnings)
    ac_names, ac_values, ac_warn = acoustic_columns(take, who, mf.rows, acoustic)
    warnings += ac_warn
    n = len(mf)
    f32 = np.float32
    wrist_q = qnormalize(mf.wrist_quat)
    finger_q = mf.finger_quats
    groups = [
        ("joint_rotvec", mf.joint_rotvec, [f"{j}.rotvec_{a}" for j in mf.joint_names for a in "xyz"]),
        ("joint_angvel", mf.joint_angvel, [f"{j}.angvel_{a}" for j in mf.joint_names for a in "xyz"]),
        ("wrist_position", mf.wrist_position, [f"{w}.pos_{a}" for w in mf.wrist_names for a in "xyz"]),
        ("wrist_rot6d", quat_to_6d(wrist_q), [f"{w}.rot6d_{i}" for w in mf.wrist_names for i in range(6)]),
        ("acoustic", ac_values, list(ac_names)),
    ]
    inputs = np.concatenate([np.asarray(v, float).reshape(n, -1) for _, v, _ in groups], axis=1)
    input_names = [name for _, _, names in groups for name in names]
    fk = _fk_tables(mf)
    tips = chain_fingertips(finger_q, fk["fk_offsets"], fk["chains"], fk["finger_fk_index"])
    targets_ok = np.all(np.isfinite(finger_q.reshape(n, -1)), axis=1)
    valid = np.all(np.isfinite(inputs), axis=1) & targets_ok
    above = np.asarray(mf.wrist_above_pelvis, bool)
    manifest = getattr(take, "manifest", {}) or {}
    out = {
        "format": np.array(FORMAT),
        "session": np.array(str(manifest.get("session", ""))),
        "take": np.array(str(manifest.get("take", Path(str(take.path)).name))),
        "participant": np.array(mf.participant or mf.asset),
        "asset": np.array(mf.asset),
        "fps": np.array(float(getattr(take, "fps", mf.fps))),
        "frame_number": mf.frame_number.astype(np.int64),
        "rows": mf.rows.astype(np.int64),
        "times": mf.times.astype(np.float64),
        "contiguous": mf.contiguous.astype(bool),
        "joint_names": np.array(mf.joint_names),
        "joint_rotvec": mf.joint_rotvec.astype(f32),
        "joint_angvel": mf.joint_angvel.astype(f32),
        "wrist_names": np.array(mf.wrist_names),
        "wrist_position": mf.wrist_position.astype(f32),
        "wrist_quat": wrist_q.astype(f32),
        "wrist_rot6d": quat_to_6d(wrist_q).astype(f32),
        "acoustic_names": np.array(ac_names, dtype=str).reshape(-1),
        "acoustic": ac_values.astype(f32),
        "input_names": np.array(input_names),
        "inputs": inputs.astype(f32),
        "finger_names": np.array(mf.finger_names),
        "finger_quat": finger_q.astype(f32),
        "finger_rot6d": quat_to_6d(finger_q).astype(f32),
        "fingertip_position": tips.astype(f32),
        "wrist_above_pelvis": above,
        "valid": valid,
        "mask": above & valid,
        **fk,
    }
    return out, warnings


# --------------------------------------------------------------------------- files


def write_synthesis(
    take: Any,
    who: str,
    path: str | os.PathLike[str],
    *,
    profile: Any = None,
    acoustic: Any = None,
    overwrite: bool = False,
) -> dict:
    """Write the synthesis ``.npz`` of ``who`` in ``take`` (layout: module docstring); a summary dict.

    ``path``: the file, or an existing directory to write ``<take>-<participant>.npz`` into.
    An existing file is not replaced unless ``overwrite`` (:class:`FileExistsError`); the file
    appears whole or not at all. ``profile``, ``acoustic``: as :func:`features.motion.motion_features`
    and :func:`acoustic_columns`. The summary: ``path``, ``frames``, ``mask_frames``,
    ``valid_frames``, ``inputs`` (names), ``acoustic`` (names), ``offset_sources`` (counts), ``warnings``.
    """
    arrays, warnings = synthesis_arrays(take, who, profile=profile, acoustic=acoustic)
    target = Path(path)
    if target.is_dir():
        target = target / f"{arrays['take'].item()}-{arrays['participant'].item()}.npz"
    if target.suffix != ".npz":
        raise ValueError(f"{target}: a synthesis file ends in .npz")
    _validate(arrays, str(target))
    for w in warnings:
        log.warning("%s", w)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=".npz.tmp", dir=target.parent)
    match_umask(fd)  # mkstemp makes it 0600: the access policy (rig.store.access) decides
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, target)
        else:
            os.link(tmp, target)  # fails if the file exists: never overwritten
            os.unlink(tmp)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    sources = arrays["fk_offset_source"].tolist()
    return {
        "path": str(target),
        "participant": arrays["participant"].item(),
        "take": arrays["take"].item(),
        "frames": int(len(arrays["times"])),
        "mask_frames": int(arrays["mask"].sum()),
        "valid_frames": int(arrays["valid"].sum()),
        "inputs": arrays["input_names"].tolist(),
        "acoustic": arrays["acoustic_names"].tolist(),
        "offset_sources": {s: sources.count(s) for s in sorted(set(sources))},
        "warnings": warnings,
    }


class SynthesisData(Mapping):
    """A loaded, validated synthesis file: a read-only mapping of the layout's keys to arrays."""

    def __init__(self, arrays: dict[str, np.ndarray], path: str = "<memory>"):
        self._arrays = arrays
        self.path = path

    def __getitem__(self, key: str) -> np.ndarray:
        return self._arrays[key]

    def __iter__(self):
        return iter(self._arrays)

    def __len__(self) -> int:
        return len(self._arrays)

    @property
    def frames(self) -> int:
        return len(self._arrays["times"])

    @property
    def input_names(self) -> list[str]:
        return self._arrays["input_names"].tolist()

    def inputs(self, masked: bool = False) -> np.ndarray:
        """The observed inputs (n, k) (only the ``mask`` frames with ``masked``)."""
        x = self._arrays["inputs"]
        return x[self._arrays["mask"]] if masked else x

    def targets(self, masked: bool = False) -> np.ndarray:
        """The finger rotations (n, 30, 4)."""
        y = self._arrays["finger_quat"]
        return y[self._arrays["mask"]] if masked else y


def load_synthesis(path: str | os.PathLike[str]) -> SynthesisData:
    """Read and validate a synthesis file; :class:`SynthesisFormatError` names what is wrong."""
    path = str(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise SynthesisFormatError(f"{path}: not a readable .npz ({exc})") from None
    _validate(arrays, path)
    return SynthesisData(arrays, path)


def _kind(a: np.ndarray) -> str:
    if a.dtype.kind == "U":
        return "str"
    return a.dtype.name


def _validate(arrays: Mapping[str, np.ndarray], where: str) -> None:
    def fail(key, text):
        raise SynthesisFormatError(f"{where}: {key}: {text}")

    if "format" not in arrays:
        fail("format", "missing: not a synthesis file")
    if str(np.asarray(arrays["format"]).item()) != FORMAT:
        fail("format", f"{np.asarray(arrays['format']).item()!r} is not {FORMAT!r}")
    missing = [k for k in LAYOUT if k not in arrays]
    if missing:
        fail(", ".join(missing), "missing")
    sizes: dict[str, int] = {}
    for key, (shape, kind) in LAYOUT.items():
        a = np.asarray(arrays[key])
        if _kind(a) != kind and not (kind == "str" and a.size == 0 and a.ndim == len(shape)):
            fail(key, f"dtype {a.dtype} is not {kind}")
        if a.ndim != len(shape):
            fail(key, f"shape {a.shape} is not {shape}")
        for dim, want in zip(a.shape, shape):
            if isinstance(want, int):
                if dim != want:
                    fail(key, f"shape {a.shape} is not {shape}")
            elif sizes.setdefault(want, dim) != dim:
                fail(key, f"shape {a.shape}: {want} = {dim}, elsewhere {sizes[want]}")
    J, A, k, K = sizes["J"], sizes["A"], sizes["k"], sizes["K"]
    if k != 6 * J + 6 + 12 + A:
        fail("inputs", f"{k} columns, expected 6·J + 18 + A = {6 * J + 18 + A}")
    parents = np.asarray(arrays["fk_parents"])
    if np.any(parents >= K) or np.any(parents < -1) or np.any(parents == np.arange(K)):
        fail("fk_parents", "indices out of range")
    chains = np.asarray(arrays["chains"])
    if np.any(chains < 0) or np.any(chains >= K):
        fail("chains", "indices out of range")
    for c in chains:
        for a, b in zip(c[:-1], c[1:]):
            if parents[b] != a:
                fail("chains", f"{arrays['fk_names'][b]} is not a child of {arrays['fk_names'][a]}")
    fi = np.asarray(arrays["finger_fk_index"])
    if (
        np.any(fi < 0)
        or np.any(fi >= K)
        or [str(arrays["fk_names"][i]) for i in fi] != [str(x) for x in arrays["finger_names"]]
    ):
        fail("finger_fk_index", "does not point at the finger_names' FK nodes")
    if not np.all(np.isfinite(arrays["fk_offsets"])):
        fail("fk_offsets", "not finite")
    q = np.asarray(arrays["finger_quat"], float)
    norms = np.linalg.norm(q, axis=-1)
    ok = np.isfinite(norms)
    if ok.any() and np.max(np.abs(norms[ok] - 1.0)) > 1e-3:
        fail("finger_quat", "not unit quaternions")
    mask, valid, above = (np.asarray(arrays[k], bool) for k in ("mask", "valid", "wrist_above_pelvis"))
    if np.any(mask != (valid & above)):
        fail("mask", "is not wrist_above_pelvis & valid")
    if np.any(~np.isfinite(np.asarray(arrays["inputs"])[valid])) or np.any(~np.isfinite(q[valid])):
        fail("valid", "marks frames with non-finite inputs or targets")
    if len(arrays["input_names"]) and arrays["acoustic_names"].size:
        tail = [str(x) for x in arrays["input_names"][-A:]] if A else []
        if tail != [str(x) for x in arrays["acoustic_names"]]:
            fail("input_names", "the acoustic columns do not end the inputs")
    t = np.asarray(arrays["times"], float)
    cont = np.asarray(arrays["contiguous"], bool)
    if len(t) > 1 and np.any(np.diff(t)[cont[1:]] <= 0):
        fail("times", "not increasing within contiguous runs")
