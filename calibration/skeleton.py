"""Bone lengths and offsets of one participant from a calibration (T-pose + range-of-motion) take.

::

    from calibration.markers import dense_markers
    from calibration.skeleton import estimate_skeleton, CalibrationError

    traj = dense_markers(take_dir, "Performer1")
    try:
        cal = estimate_skeleton(traj)                  # strict: raises on anything it cannot stand behind
    except CalibrationError as exc:
        print(exc, "->", exc.what_to_redo)
    cal.bones["LFArm"].length_m, cal.bones["LFArm"].confidence
    cal.to_json()                                     # {"method", "bones": {...}, "missing": {...}, "problems": [...]}

What is estimated, in Motive's bone names (length of B = distance from B's parent's joint
to B's joint; ``offset_m`` that vector in the skeleton frame of the T-pose, where every
bone frame is parallel to the skeleton's: +Y up, +Z forward, +X the participant's left):
every bone of the 51-bone full-body + fingers skeleton. ``Hip`` is the hip height: the
vertical distance from the pelvis centre (midway between the hip joint centres) down to the
floor (Motive's ground plane, y = 0, where the balls of the feet stand) in the T-pose.
``LToe``/``RToe`` (ankle -> ball of the foot) are *not* estimated: the two toe markers lie
nearly along the toe joint's axis, so the ball joint is unobservable from them; they are in
``missing`` with that reason (:data:`UNOBSERVABLE`) and do not make the take fail. Tips (the
head above the head joint, fingertips, toes) are not bones of the model definition;
:attr:`SkeletonCalibration.tips` gives the distance from the last joint to the tip marker, a
lower bound (the marker sits on the nail or the scalp, short of the tip).

Method (why not per-joint SCoRE + sphere fits): the suit leaves whole segments without
markers (``Ab``, ``Neck``, ``<S>Foot``, ``<S>Thumb1``) and most segments with only two
(one per phalanx on the glove), so most joints cannot be reached by a rigid fit of their
own segment's cluster. Instead the body is split into chains hanging from a segment that
*can* be fitted rigidly, and each chain is calibrated by **bundle adjustment** of a
kinematic model to the markers over a few hundred frames spread over the take:

1. T-pose (found automatically, or ``tpose_frames``): its median marker positions give the
   cluster templates of the pelvis (4 waist markers) and the thorax (4 back/chest markers)
   in the T-pose frame (Y up, X from the right to the left waist markers, level).
2. Per frame, the pelvis and thorax poses by weighted Kabsch (SVD) on their visible
   markers (>= 3).
3. Chains, each a tiny forward-kinematics model with unknown joint offsets, unknown marker
   offsets (each marker in its segment's frame), unknown hinge axes and per-frame joint
   rotations: spine + head (``Ab Chest Neck Head`` from the pelvis), each leg
   (``Thigh Shin Foot Toe`` from the pelvis), each arm (``Shoulder UArm FArm Hand`` from
   the thorax) and each hand with its five fingers as one tree (``Hand`` and 3 bones per
   finger, from the arm's solved forearm frame, in frames chosen to cover the fingers'
   poses: the two hand markers alone would leave the hand's rotation, and so every
   knuckle, off by as much as the markers' noise). Ball joints
   have 3 rotational DoF; the finger/thumb IP joints (and the thumb MCP) and the toes are
   hinges about an estimated axis: with one marker per phalanx a ball joint there would
   leave the phalanx lengths unobservable, and anatomically they are hinges.
   Solved by Levenberg-Marquardt with the Schur complement (per-frame blocks eliminated),
   the per-marker residuals reweighted each iteration (Cauchy, so swaps and ghost markers
   lose their pull), missing markers simply absent (dropout robustness: a frame is used
   by whatever it shows; a finger counts in a frame only with all three of its markers).
   A finger's two hinges reach the same tip bent either way, so once the geometry has
   settled every frame is also tried the other way (and badly fitting ones from a grid of
   angles), finger by finger, and the fit repeated. The T-pose frames carry a weak prior "every local rotation is
   zero", which fixes the frames of hidden segments (and the offsets' directions) without
   biasing any length; offsets have a weak anthropometric prior (3 cm), only felt along
   directions the data leave undetermined: a joint that did not move.
4. Lengths = |offset|; the standard error of each length from the Gauss-Newton covariance
   (residual scale from the fit). ``confidence = 1 / (1 + (se / 1 mm)^2)``, scaled down when
   fewer than 150 frames saw the bone's markers.

Every joint's range of motion is measured from the solved rotations; a joint that moved
less than 8 deg (or whose length's standard error exceeds 1.5 mm), or a length outside
anatomical bounds, makes the bone "missing" with the reason, and (default ``strict=True``)
a :class:`CalibrationError` telling the operator what to redo. Participant out of view or a
hand never seen fail early, before any fitting. A 60 s take of one participant takes a
few seconds.

The stages live in their own modules: :mod:`calibration.tpose` (finding the T-pose and its
frame), :mod:`calibration.skeleton_fit` (steps 1-3: clusters, chains, hands),
:mod:`calibration.chain` and :mod:`calibration.bundle` (the chain model and its bundle
adjustment), :mod:`calibration.skeleton_assembly` (step 4 and the checks) and
:mod:`calibration.skeleton_result` (what is returned); this module runs them.
"""

from __future__ import annotations

from .markers import MarkerTrajectories
from .skeleton_assembly import assemble_skeleton
from .skeleton_fit import SkeletonFit
from .skeleton_result import METHOD, UNOBSERVABLE, BoneEstimate, CalibrationError, SkeletonCalibration, joint_name

__all__ = [
    "BoneEstimate",
    "CalibrationError",
    "METHOD",
    "SkeletonCalibration",
    "UNOBSERVABLE",
    "estimate_skeleton",
    "joint_name",
]


def estimate_skeleton(
    trajectories: MarkerTrajectories,
    *,
    tpose_frames=None,
    strict: bool = True,
    max_frames: int = 200,
    fps: float | None = None,
) -> SkeletonCalibration:
    """Bone lengths and offsets of one participant from a T-pose + range-of-motion take (see the module docstring).

    ``tpose_frames``: rows of ``trajectories`` in the T-pose (default: found, the first still
    T-pose of >= 0.25 s). ``strict`` (default): raise :class:`CalibrationError` if any bone
    cannot be estimated or is implausible; otherwise return what could be estimated, with
    ``missing`` and ``problems`` saying what could not. Out of view and a missing hand always raise.
    """
    fit = SkeletonFit(trajectories, fps)
    fit.find_tpose(tpose_frames)
    fit.fit_clusters()
    failed = fit.fit_body(max_frames)
    failed |= fit.fit_hands(max_frames)
    result = assemble_skeleton(fit, failed)
    if strict:
        result.check()
    return result
