"""The calibration routine of one participant: three short takes, three analyses, one profile.

::

    from calibration.routine import CalibrationRoutine

    routine = CalibrationRoutine(coordinator, "P01", asset="Performer1", channel=0, store=ProfileStore(root),
                                 prompt=print, simulated=True)
    result = routine.run()             # records, analyses, saves the profile (or raises with what to redo)
    result.profile.version, result.report_lines()

Steps (each one take in session ``calibration``, named ``<participant>-<step>`` and
``-2``, ``-3`` … when redone, never overwritten):

``rom``     T-pose, then the range-of-motion video (gestures and large movements; the full
            video or the quick one, :func:`calibration_steps`):
            :func:`calibration.skeleton.estimate_skeleton` → bone lengths and offsets.
``audio``   silence, then reading aloud: :func:`calibration.audio.audio_levels` (noise
            floor, speech level, peak, clipping, gain), the bleed into the other headset,
            and the channel check (the channel that follows this participant's speech).
``claps``   five claps: :func:`calibration.latency.clap_check`, the audio↔mocap offset of
            each clap against the take's sync map.

``prompt`` receives what the operator should say or do; ``confirm`` (optional) is called
before each step and may block until the operator is ready. On the simulated rig
(``simulated=True``) each step also cues the simulated participant through Motive's command
channel (``SimActivity,<asset>,<activity>``), which real Motive ignores.

The range-of-motion fit (10-20 s) runs in a separate process at a low priority while the
next steps record (``background=False``: before them); its result is awaited before the
profile is written. A step whose analysis fails is redone (the operator is told what to redo; a
failed range of motion after the other steps) up to ``attempts`` times in all; ``redo``
(optional) is asked first and may decline. The last failure raises :class:`CalibrationFailed`
naming the step and what to redo; no profile is written from a failed routine, and earlier
profiles stay as they are. Every attempt's take is kept. ``session`` (default
``calibration``) is the session the takes go to; a session runner passes its own.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from rig.coordinator import Coordinator

from .errors import CalibrationError
from .profile import ParticipantProfile, ProfileStore

__all__ = [
    "CUE_SETTLE_S",
    "CalibrationRoutine",
    "CalibrationFailed",
    "CalibrationResult",
    "ROM_VIDEOS",
    "STEPS",
    "Step",
    "calibration_steps",
]

log = logging.getLogger(__name__)

SESSION = "calibration"
#: A simulated performer changes activity 0.1 s after its ``SimActivity`` cue arrives (its markers
#: reappear then): the routine waits this long after its last cues, so that the next take does not
#: start with a performer still out of view.
CUE_SETTLE_S = 0.2


@dataclass(frozen=True)
class Step:
    name: str
    prompt: str
    cues: tuple[tuple[float, str], ...]  # (seconds into the take, simulated activity)
    seconds: float


_ROM_PROMPT = (
    "{p}: stand in the T-pose (arms out, palms down) until told, then follow the video: "
    "gestures and large movements of the whole body and every finger"
)
STEPS = (
    Step("rom", _ROM_PROMPT, ((0.0, "tpose"), (3.0, "rom")), 3.0 + 61.0),  # the video runs 59 s
    Step(
        "audio",
        "{p}: stay silent for four seconds, then read the passage aloud until told to stop",
        ((0.0, "silent"), (4.0, "speak")),
        12.0,
    ),
    Step(
        "claps",
        "{p}: clap five times in front of your chest, about once a second, hands in view",
        ((0.5, "claps"),),
        8.0,
    ),
)


#: The ROM videos (``[calibration] rom`` of a protocol, ``rig calibrate --rom``): ``full`` is the
#: 59-s video; ``quick`` shows the same movements at three times the pace (20 s), for a demo or a
#: short session: the skeleton's fit uses a few hundred frames of the routine, so it needs every
#: pose, not the time (0.2 mm RMS on the simulator either way).
ROM_VIDEOS = {
    "full": STEPS[0],
    "quick": Step(
        "rom", _ROM_PROMPT.replace("the video", "the quick video"), ((0.0, "tpose"), (3.0, "rom-quick")), 3.0 + 21.5
    ),
}


def calibration_steps(names=("rom", "audio", "claps"), *, rom: str = "full") -> tuple[Step, ...]:
    """The steps named (in the routine's order), the range of motion with the ``rom`` video (see :data:`ROM_VIDEOS`)."""
    if rom not in ROM_VIDEOS:
        raise ValueError(f"unknown ROM video {rom!r} (accepted: {', '.join(ROM_VIDEOS)})")
    unknown = sorted(set(names) - {s.name for s in STEPS})
    if unknown:
        raise ValueError(
            f"unknown calibration step(s) {', '.join(unknown)} (accepted: {', '.join(s.name for s in STEPS)})"
        )
    return tuple(ROM_VIDEOS[rom] if s.name == "rom" else s for s in STEPS if s.name in names)


class CalibrationFailed(CalibrationError, RuntimeError):
    """A step gave no usable result; ``step`` and ``what_to_redo`` say what the operator should do."""

    def __init__(self, step: str, message: str, what_to_redo: str | None = None) -> None:
        self.step = step
        self.problem = message  # what went wrong, without what to redo
        self.what_to_redo = what_to_redo or f"redo the {step} step"
        super().__init__(f"calibration step {step!r}: {message} — {self.what_to_redo}")

    def __reduce__(self):  # comes back whole from the analysis process
        return (type(self), (self.step, self.problem, self.what_to_redo))


@dataclass
class CalibrationResult:
    profile: ParticipantProfile
    path: Path
    takes: dict[str, str]
    warnings: list[str] = field(default_factory=list)

    def report_lines(self) -> list[str]:
        return report_lines(self.profile) + [f"warning: {w}" for w in self.warnings]


class CalibrationRoutine:
    def __init__(
        self,
        coordinator: Coordinator,
        participant: str,
        *,
        asset: str,
        channel: int,
        store: ProfileStore,
        other_channel: int | None = None,
        other_asset: str | None = None,
        prompt: Callable[[str], None] = log.info,
        confirm: Callable[[str], None] | None = None,
        simulated: bool = False,
        steps=STEPS,
        session: str = SESSION,
        attempts: int = 2,
        redo: Callable[["CalibrationFailed"], bool] | None = None,
        background: bool = True,
    ) -> None:
        self.coordinator = coordinator
        self.participant = participant
        self.asset = asset
        self.channel = int(channel)
        self.other_channel = other_channel
        self.other_asset = other_asset
        self.store = store
        self.prompt = prompt
        self.confirm = confirm
        self.simulated = simulated
        self.steps = tuple(steps)
        self.session = session
        self.attempts = max(1, int(attempts))
        self.redo = redo
        self.background = background
        self.takes: dict[str, Path] = {}

    # ------------------------------------------------------------------ recording

    def _cue(self, asset: str, activity: str) -> None:
        if not self.simulated:
            return
        reply = self.coordinator.natnet_command(f"SimActivity,{asset},{activity}")
        if not reply.get("ok"):
            log.warning("the simulated participant did not take the cue %r: %s", activity, reply.get("error"))

    def _take_name(self, step: str) -> str:
        base = f"{self.participant}-{step}"
        session_dir = Path(self.coordinator.root) / self.session
        n, name = 1, base
        while (session_dir / name).exists():
            n += 1
            name = f"{base}-{n}"
        return name

    def record(self, step: Step) -> Path:
        """Record one step's take (prompting and cueing on its schedule); returns the finalized take."""
        text = step.prompt.format(p=self.participant)
        if self.confirm is not None:
            self.confirm(text)
        self.prompt(text)
        take = self.coordinator.start_take(
            self._take_name(step.name),
            session=self.session,
            participants=(self.participant,),
            protocol_step=f"calibration: {step.name}",
            cast={self.participant: {"asset": self.asset, "channel": self.channel + 1}},
        )
        started = time.monotonic()
        for at, activity in step.cues:
            time.sleep(max(0.0, at - (time.monotonic() - started)))
            self._cue(self.asset, activity)
            self.coordinator.mark(f"cue {activity}", activity=activity, at_s=round(time.monotonic() - started, 3))
        time.sleep(max(0.0, step.seconds - (time.monotonic() - started)))
        manifest = self.coordinator.stop_take(wait=True)
        if manifest.get("state") not in ("ready", "recovered"):
            raise CalibrationFailed(step.name, f"the take {take.path} did not finalize: {manifest.get('error')}")
        self.takes[step.name] = take.path
        return take.path

    # ------------------------------------------------------------------ the routine

    def run(self) -> CalibrationResult:
        """Record and analyse every step; save and return the profile."""
        if self.other_asset:
            self._cue(self.other_asset, "absent")  # alone in the volume while calibrating
        parts: dict[str, Any] = {}
        warnings: list[str] = []
        pool = None
        try:
            fitting: tuple[Step, Future] | None = None
            for step in self.steps:
                if step.name == "rom" and self.background and step is not self.steps[-1]:
                    # the skeleton's fit (10-20 s) runs while the next steps record; a failed fit is redone after them
                    path = self.record(step)
                    pool = ProcessPoolExecutor(
                        1, mp_context=multiprocessing.get_context("spawn"), initializer=_analysis_process_init
                    )
                    fitting = (step, pool.submit(analyse_rom, path, self.asset, Path(self.coordinator.root)))
                    continue
                parts[step.name], step_warnings = self._run_step(step)
                warnings += step_warnings
            if fitting is not None:
                parts["rom"], step_warnings = self._fitted(*fitting)
                warnings += step_warnings
        finally:
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)  # after a failure elsewhere: do not wait for the fit
            self._cue(self.asset, "conversation")
            if self.other_asset:
                self._cue(self.other_asset, "conversation")
            if self.simulated:  # a cue takes effect 0.1 s after it arrives: the next take starts with both in view
                time.sleep(CUE_SETTLE_S)
        root = Path(self.coordinator.root)
        profile = ParticipantProfile.new(
            self.participant,
            skeleton=parts.get("rom"),
            audio=parts.get("audio"),
            latency=parts.get("claps"),
            takes=[str(p.relative_to(root)) for p in self.takes.values()],
        )
        path = self.store.save(profile)
        return CalibrationResult(profile, path, {k: str(v) for k, v in self.takes.items()}, warnings)

    def _run_step(self, step: Step, first_attempt: int = 1) -> tuple[dict, list[str]]:
        """Record and analyse one step, redoing it after a failure while attempts remain."""
        for attempt in range(first_attempt, self.attempts + 1):
            path = self.record(step)
            try:
                return getattr(self, f"_analyse_{step.name}")(path, step)
            except CalibrationFailed as exc:
                self._may_redo(exc, attempt)
        raise AssertionError("unreachable")

    def _fitted(self, step: Step, fit: Future) -> tuple[dict, list[str]]:
        """The result of a step analysed in the background; redone (recorded and analysed here) if it failed."""
        try:
            return fit.result()
        except CalibrationFailed as exc:
            self._may_redo(exc, 1)
        except Exception as exc:  # the analysis process died (killed, out of memory): fit here instead
            log.error(
                "the range-of-motion fit of %s failed in its process (%s: %s); fitting here",
                self.participant,
                type(exc).__name__,
                exc,
            )
            try:
                return self._analyse_rom(self.takes[step.name], step)
            except CalibrationFailed as failed:
                self._may_redo(failed, 1)
        return self._run_step(step, first_attempt=2)

    def _may_redo(self, exc: CalibrationFailed, attempt: int) -> None:
        """After attempt ``attempt`` failed with ``exc``: raise it, unless another attempt may follow (then say so)."""
        if attempt >= self.attempts or (self.redo is not None and not self.redo(exc)):
            raise exc
        log.warning(
            "calibration of %s: %s; redoing (attempt %d of %d)", self.participant, exc, attempt + 1, self.attempts
        )
        self.prompt(f"{self.participant}: that did not work ({exc.problem}). Again: {exc.what_to_redo}")

    # ------------------------------------------------------------------ analyses

    def _analyse_rom(self, take: Path, step: Step) -> tuple[dict, list[str]]:
        return analyse_rom(take, self.asset, Path(self.coordinator.root))

    def _analyse_audio(self, take: Path, step: Step) -> tuple[dict, list[str]]:
        from rig.take import audio_segments, read_audio

        from .audio import AudioCalibrationError, audio_levels, bleed, check_channels

        segments = audio_segments(take)
        if not segments:
            raise CalibrationFailed(
                step.name, f"the take {take} has no audio", "check the audio interface, then redo the audio step"
            )
        total = segments[-1].stop_position
        rate = segments[0].sample_rate
        signal = read_audio(take, 0, total)
        speech_from = step.cues[-1][0] + 0.5
        silence = [(0.3, step.cues[-1][0] - 0.3)]
        speech = [(speech_from, total / rate - 0.2)]
        try:
            levels = audio_levels(
                signal, rate, speaker_segments={self.channel: speech}, silence_segments={self.channel: silence}
            )
            channel_check = check_channels(
                signal, rate, expected={self.participant: self.channel}, speaking=self.participant, segments=speech
            )
            leak = bleed(signal, rate, {self.channel: speech}) if self.other_channel is not None else None
        except AudioCalibrationError as exc:
            raise CalibrationFailed(step.name, str(exc), getattr(exc, "what_to_redo", None)) from exc
        mine = levels[self.channel]
        part = {
            "take": str(take.relative_to(self.coordinator.root)),
            "channel": self.channel,
            **_as_dict(mine),
            "channel_check": _as_dict(channel_check),
        }
        if leak is not None:
            part["bleed_db"] = _as_dict(leak)
        warnings = []
        if getattr(channel_check, "swapped", False):
            warnings.append(
                f"{self.participant}'s speech is loudest on input {getattr(channel_check, 'found', '?')}, "
                f"not {self.channel}: the headsets are swapped (fix the cabling or the configuration)"
            )
        return part, warnings

    def _analyse_claps(self, take: Path, step: Step) -> tuple[dict, list[str]]:
        from .latency import ClapCheckError, clap_check

        try:
            report = clap_check(take, asset=self.asset, channel=self.channel)
        except ClapCheckError as exc:
            raise CalibrationFailed(step.name, str(exc), getattr(exc, "what_to_redo", None)) from exc
        part = {"take": str(take.relative_to(self.coordinator.root)), **_as_dict(report)}
        return part, list(getattr(report, "flags", []) or [])


def analyse_rom(take: Path, asset: str, root: Path) -> tuple[dict, list[str]]:
    """The skeleton part of a profile from a range-of-motion take, and its warnings.

    Raises :class:`CalibrationFailed`.
    """
    from .markers import MarkerLayoutError, dense_markers
    from .skeleton import CalibrationError, estimate_skeleton

    try:
        trajectories = dense_markers(take, asset)
        result = estimate_skeleton(trajectories, strict=False)
        failing = {b: r for b, r in result.missing.items() if not _may_be_missing(b)}
        if failing or not result.bones:
            result.check()  # raises what strict estimation would, with what to redo
    except MarkerLayoutError as exc:
        raise CalibrationFailed(
            "rom",
            str(exc),
            f"check that Motive streams the skeleton asset {asset!r} "
            "with its labeled markers, then redo the range-of-motion take",
        ) from exc
    except CalibrationError as exc:  # its message alone: what to redo is said once, by CalibrationFailed
        raise CalibrationFailed("rom", exc.message, exc.what_to_redo) from exc
    part = result.to_json() if hasattr(result, "to_json") else dict(result)
    part.update(take=str(Path(take).relative_to(root)), asset=asset)
    return part, list(getattr(result, "problems", []) or [])


#: The analysis process runs this much nicer than ordinary programs: the recorders (and a
#: simulator in the same host) keep the CPU while the next steps record.
ANALYSIS_NICENESS = 10


def _analysis_process_init() -> None:
    try:
        os.nice(ANALYSIS_NICENESS)
    except OSError:
        pass


def _may_be_missing(bone: str) -> bool:
    """Bones a profile may lack (listed as missing with the reason): the toes, which this marker set
    cannot locate, and the fingertip phalanges, the least observed (one marker each); any other bone
    that could not be estimated fails the step."""
    return (
        bone.endswith("Toe")
        or bone.endswith("3")
        and any(f in bone for f in ("Thumb", "Index", "Middle", "Ring", "Pinky"))
    )


def _as_dict(obj: Any) -> Any:
    if obj is None or isinstance(obj, (dict, list, str, int, float, bool)):
        return obj
    if hasattr(obj, "to_json"):
        return obj.to_json()
    from dataclasses import asdict, is_dataclass

    if is_dataclass(obj):
        return asdict(obj)
    return dict(obj)


def report_lines(profile: ParticipantProfile) -> list[str]:
    """A readable report of a profile, for ``rig calibrate`` and ``rig calibrate report``."""
    lines = [f"participant {profile.participant}: profile v{profile.version} ({profile.created_utc})"]
    sk = profile.skeleton or {}
    bones = sk.get("bones") or {}
    if bones:
        low = [b for b, e in bones.items() if e.get("confidence", 1.0) < 0.5]
        lines.append(
            f"  skeleton  {len(bones)} bones by {sk.get('method', '?')}"
            + (f"; low confidence: {', '.join(low)}" if low else "")
        )
        for name in ("LUArm", "LFArm", "LHand", "RUArm", "RFArm", "RHand", "LShin", "LFoot", "LIndex2", "RIndex2"):
            if name in bones:
                e = bones[name]
                lines.append(
                    f"            {name:<8} {e['length_m'] * 1000:7.1f} mm  (confidence {e.get('confidence', 0):.2f})"
                )
        for bone, reason in (sk.get("missing") or {}).items():
            lines.append(f"            {bone}: not estimated ({reason})")
    audio = profile.audio or {}
    if audio:

        def db(key):
            v = audio.get(key)
            return "-" if v is None else f"{v:.1f}"

        lines.append(
            f"  audio     input {audio.get('channel')}: floor {db('noise_floor_dbfs')} dBFS, "
            f"speech {db('speech_dbfs')} dBFS, "
            f"peak {db('peak_dbfs')} dBFS, clipped {audio.get('clipped_samples', 0)}, gain {db('gain_db')} dB"
        )
    lat = profile.latency or {}
    if lat:
        mean, spread = lat.get("mean_offset_ms"), lat.get("spread_ms")
        lines.append(
            f"  latency   {lat.get('claps', '?')} claps: audio - mocap {mean if mean is None else f'{mean:+.2f}'} ms, "
            f"spread {spread if spread is None else f'{spread:.2f}'} ms"
            + (f"; flags: {', '.join(lat.get('flags') or [])}" if lat.get("flags") else "")
        )
    return lines
