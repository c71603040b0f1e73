"""The simulated performers follow the calibration routine: T-pose, range of motion, claps, silence, reading, absence."""

from __future__ import annotations

import csv
import json
import math
import time

import numpy as np
import pytest

from rig.devices.skeleton import BONE_NAMES, GLOVE_MARKERS, MARKER_NAMES, bone_index
from rig.natnet import ModelDefinitions
from rig.natnet.client import NatNetClient
from rig.sim.activities import ACTIVITIES, BLEND_S, CLAP_COUNT, ROM_DURATION_S, ROM_QUICK_DURATION_S, ROM_QUICK_PACE, Activities
from rig.sim.conversation import Conversation
from rig.sim.faults import FaultPlan, FaultSpecError
from rig.sim.headsets import HeadsetSignal
from rig.sim.performers import Performers
from rig.sim.rig import SimConfig, SimRig
from rig.sim.timeline import Timeline

from natnet_server import free_udp_port

FS = 48_000


def make(seed: int = 3, **kwargs) -> Performers:
    return Performers(Conversation(seed=seed), seed=seed, occlusion_rate=kwargs.pop("occlusion_rate", 0.0), **kwargs)


def signal(perf: Performers, **kwargs) -> HeadsetSignal:
    return HeadsetSignal(perf.conversation, Timeline(fps=90, sample_rate=FS), seed=1, activities=perf.activities, **kwargs)


def rotation_vectors(q: np.ndarray) -> np.ndarray:
    """Axis × angle (rad) of unit quaternions (…, 4) (x, y, z, w), the short way round."""
    q = q * np.where(q[..., 3:4] < 0, -1.0, 1.0)
    s = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    return q[..., :3] / np.maximum(s, 1e-12)[..., None] * angle[..., None]


def dbfs_rms(x: np.ndarray) -> float:
    return 20 * math.log10(max(float(np.sqrt(np.mean(np.asarray(x, np.float64) ** 2))) * math.sqrt(2), 1e-12))


HAND_MARKERS = {side: [i for i, n in enumerate(MARKER_NAMES) if n in GLOVE_MARKERS and n.startswith(side)] for side in "LR"}


# ---------------------------------------------------------------------- the schedule


def test_schedule_switches_blends_and_the_last_cue_wins():
    acts = Activities(("A", "B"))
    assert not acts.any and acts.activity_at(0, 100.0) == "conversation"
    acts.set("A", "rom", 10.0)
    acts.set(0, "claps", 20.0)
    acts.set(0, "silent", 30.0)
    acts.set(0, "tpose", 25.0)  # drops the later cue
    assert acts.changes(0) == ((10.0, "rom"), (20.0, "claps"), (25.0, "tpose"))
    assert [acts.activity_at(0, t) for t in (9.9, 10.0, 21.0, 40.0)] == ["conversation", "rom", "claps", "tpose"]
    assert acts.latest(0) == "tpose" and acts.latest(1) == "conversation"
    t = np.linspace(19.0, 22.0, 301)
    parts = acts.weights(0, t)
    assert [p[0] for p in parts] == ["rom", "claps"]
    total = sum(p[2] for p in parts)
    assert np.allclose(total, 1.0) and all((p[2] >= 0).all() for p in parts)
    claps = parts[1][2]
    assert claps[t <= 20.0].max() == 0 and claps[t >= 20.0 + BLEND_S].min() == 1.0
    # claps after the next cue (25 s) do not happen: offsets 1.5 s, then about 1 s apart
    assert [i for _, i, _ in acts.clap_times(0)] == [1, 2, 3, 4]
    with pytest.raises(ValueError, match="activities are"):
        acts.set(0, "dance", 1.0)
    with pytest.raises(ValueError, match="no performer"):
        acts.set("C", "rom", 1.0)
    with pytest.raises(ValueError, match="0-based"):
        acts.set(2, "rom", 1.0)
    assert set(ACTIVITIES) == {"conversation", "tpose", "rom", "rom-quick", "claps", "silent", "speak", "absent"}


def test_no_activity_leaves_the_conversation_bit_identical():
    plain, cued = make(occlusion_rate=0.02), make(occlusion_rate=0.02)
    cued.set_activity(1, "tpose", at=50.0)
    for k in (0, 900, 4000):
        a, b = plain.frame(k, k / 90), cued.frame(k, k / 90)
        assert np.array_equal(a.joints, b.joints) and np.array_equal(a.occluded, b.occluded)
        assert a.labeled_markers.records.tobytes() == b.labeled_markers.records.tobytes()
    # the occlusion calibration does not see the activities
    assert np.array_equal(plain._occlusion_probabilities(), cued._occlusion_probabilities())
    x = signal(plain).render(0, 4 * FS)
    y = signal(cued).render(0, 4 * FS)
    assert np.array_equal(x, y)


# ---------------------------------------------------------------------- poses


def test_tpose_is_the_rest_pose_with_a_little_sway_and_the_switch_is_smooth():
    perf = make()
    perf.set_activity(0, "tpose", at=5.0)
    perf.set_activity("Performer2", "tpose", at=5.0)
    held = perf.motion(np.arange(5.0 + BLEND_S, 12.0, 1 / 30))
    angles = np.linalg.norm(rotation_vectors(held.local_quaternions[:, :, 1:]), axis=-1)
    assert np.degrees(angles.max()) < 5.0  # every bone within 5° of the rest pose
    facing = [np.eye(3), np.diag([-1.0, 1.0, -1.0])]
    for p in (0, 1):
        r = held.world_rotations[:, p, 0] @ facing[p].T
        assert np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)).max()) < 3.0
    arms = held.joints[:, 0, bone_index("LHand")] - held.joints[:, 0, bone_index("LUArm")]
    assert np.allclose(arms[:, 1], 0.0, atol=0.03) and (arms[:, 0] > 0.4).all()  # the left arm out along +X, level
    # from conversation into the T-pose and back: no jumps at 360 fps
    perf.set_activity(0, "conversation", at=12.0)
    t = np.arange(4.5, 13.0, 1 / 360)
    joints = perf.motion(t).joints
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1)
    assert step.max() < 0.03  # the arms swing up in BLEND_S (fingertips up to ~8 m/s) but never jump
    accel = np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1)
    assert accel.max() < 0.1 * step.max()  # the velocity changes smoothly from frame to frame


BALL_JOINTS = {  # bone (its joint) → degrees that at least two axes must reach
    "Ab": 15, "Chest": 15, "Neck": 20, "Head": 20, "LShoulder": 15, "LUArm": 45, "LFArm": 45, "LHand": 20,
    "LThigh": 30, "LFoot": 15, "LThumb1": 25, **{f"L{f}1": 5 for f in ("Index", "Middle", "Ring", "Pinky")},
}  # fmt: skip


def test_rom_takes_every_joint_far_off_its_rest_pose():
    assert 40.0 <= ROM_DURATION_S <= 60.0
    perf = make()
    start = 3.0
    perf.set_activity(0, "rom", at=start)
    perf.set_activity(1, "rom", at=start + 2.0)
    m = perf.motion(np.arange(start, start + ROM_DURATION_S + 2.0, 1 / 60))
    for p in (0, 1):
        rv = np.abs(rotation_vectors(m.local_quaternions[:, p]))  # (n, 51, 3)
        peak = np.degrees(rv.max(axis=0))
        total = np.degrees(np.linalg.norm(rotation_vectors(m.local_quaternions[:, p]), axis=-1).max(axis=0))
        for name, threshold in BALL_JOINTS.items():
            for bone in {name, "R" + name[1:]} if name[0] == "L" else {name}:
                axes = np.sort(peak[bone_index(bone)])[::-1]
                assert axes[1] >= threshold, f"performer {p + 1} {bone}: {axes.round(1)}° (need two axes ≥ {threshold}°)"
        for side in "LR":
            assert total[bone_index(f"{side}Shin")] >= 70  # the knee
            for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
                for j in (1, 2, 3):
                    bone = f"{side}{finger}{j}"
                    assert total[bone_index(bone)] >= 60, f"{bone} flexes only {total[bone_index(bone)]:.0f}°"
                    assert total[bone_index(bone)] <= 95  # and stays human
    assert np.isfinite(m.joints).all()
    # then the T-pose again
    after = perf.motion(np.array([start + ROM_DURATION_S + 1.0]))
    assert np.degrees(np.linalg.norm(rotation_vectors(after.local_quaternions[0, 0, 1:]), axis=-1).max()) < 4.0



def test_the_quick_rom_is_the_same_routine_at_three_times_the_pace():
    assert ROM_QUICK_PACE == 3.0 and ROM_QUICK_DURATION_S == pytest.approx(ROM_DURATION_S / 3)
    full, quick = make(), make()
    full.set_activity(0, "rom", at=2.0)
    quick.set_activity(0, "rom-quick", at=2.0)
    # away from the blend into the routine, the quick pose at 2 + u/3 is the full pose at 2 + u, up to the idle sway
    u = np.arange(1.0, ROM_DURATION_S, 0.5)
    a = full.motion(2.0 + u).local_quaternions[:, 0]
    b = quick.motion(2.0 + u / ROM_QUICK_PACE).local_quaternions[:, 0]
    dot = np.abs(np.sum(a * b, axis=-1)).clip(0, 1)
    differ = np.degrees(2 * np.arccos(dot))
    assert np.median(differ) < 1.0 and differ.max() < 10.0  # the idle sway differs by time, a few degrees at most
    rv = np.degrees(np.linalg.norm(rotation_vectors(b), axis=-1))
    assert rv[:, bone_index("LShin")].max() >= 70 and rv[:, bone_index("RIndex2")].max() >= 60


# ---------------------------------------------------------------------- claps


@pytest.fixture(scope="module")
def clapping():
    perf = make()
    perf.set_activity(0, "claps", at=10.0)
    perf.set_activity(1, "silent", at=9.0)
    return perf


def test_clap_contacts_are_where_the_hands_meet(clapping):
    perf = clapping
    claps = perf.claps_between(0.0, 100.0)
    assert [c.index for c in claps] == list(range(1, CLAP_COUNT + 1)) and {c.performer for c in claps} == {0}
    gaps = np.diff([c.T for c in claps])
    assert ((gaps > 0.9) & (gaps < 1.1)).all()
    for clap in claps:
        t = np.concatenate([np.arange(clap.T - 0.3, clap.T + 0.3, 1 / 360), [clap.T]])
        order = np.argsort(t)
        m = perf.motion(t)  # sorted
        t = t[order]
        gap = np.linalg.norm(m.markers[:, 0, HAND_MARKERS["L"]].mean(1) - m.markers[:, 0, HAND_MARKERS["R"]].mean(1), axis=1)
        i = int(np.argmin(gap))
        assert abs(t[i] - clap.T) < 1e-9  # the glove markers are closest at the contact
        assert gap[i] < 0.05  # two hands' thickness apart: the backs of touching hands
        palms = perf._palms(m.joints, m.world_rotations, 0)
        touch = np.linalg.norm(palms[:, 0] - palms[:, 1], axis=1)
        assert touch[i] < 1e-3 and np.allclose(palms[i].mean(0), clap.point, atol=1e-6)
        # they arrive fast and stop dead
        closing = (touch[i - 3] - touch[i]) * 120.0
        opening = (touch[i + 3] - touch[i]) * 120.0
        assert closing > 1.0 and opening < 0.25 * closing
        # in front of the chest, towards the other performer
        chest = m.joints[i, 0, bone_index("Chest")]
        assert 0.2 < clap.point[2] - m.joints[i, 0, 0, 2] < 0.6 and abs(clap.point[1] - chest[1]) < 0.25
        own, other = clap.mic_distance
        assert 0.3 <= own <= 0.5 and 0.8 <= other <= 1.6
        assert clap.travel_s[0] == pytest.approx(own / 343.0) and clap.travel_s[1] == pytest.approx(other / 343.0)


def onset(x: np.ndarray, threshold: float) -> int:
    return int(np.flatnonzero(np.abs(x) > threshold)[0])


def test_clap_sound_reaches_each_headset_after_its_travel_time(clapping):
    sig = signal(clapping)
    claps = clapping.claps_between(0.0, 100.0)
    first = int(claps[0].T * FS) - FS // 2
    x = sig.render(first, 6 * FS).astype(np.float64)
    for clap in claps:
        n_c = int(clap.T * FS)
        arrivals = []
        for mic in (0, 1):
            window = x[n_c - first : n_c - first + FS // 20, mic]
            truth = sig.clap_arrival_sample(clap, mic)
            found = n_c + onset(window, 0.05)
            assert abs(found - truth) / FS < 0.2e-3  # onset within 0.2 ms of the truth
            assert found - truth < 1.0
            peak = 20 * math.log10(np.abs(window).max())
            assert (-10.0 <= peak <= -3.0) if mic == 0 else (-20.0 <= peak < -8.0)
            arrivals.append(found)
        assert arrivals[0] < arrivals[1]  # the clapper's own mic hears it first
    # blocks of any size see the same claps
    n0 = int(claps[2].T * FS) - 100
    whole = sig.render(n0, 2000)
    parts = np.concatenate([signal(clapping).render(n0, 77), signal(clapping).render(n0 + 77, 1923)])
    assert np.array_equal(whole, parts)


def test_clap_frames_show_the_hands_and_the_other_performer_stays_put(clapping):
    clap = clapping.claps_between(0.0, 100.0)[0]
    k = round(clap.T * 360)
    f = clapping.frame(k, k / 360)
    visible = {(int(m), int(i)) for m, i in zip(f.labeled_markers.model_id, f.labeled_markers.marker_id)}
    for side in "LR":
        assert all((1, i + 1) in visible for i in HAND_MARKERS[side])


# ---------------------------------------------------------------------- audio levels


def test_silent_and_speak_levels():
    perf = make()
    plain = signal(make())
    perf.set_activity(0, "speak", at=5.0)
    perf.set_activity(1, "silent", at=5.0)
    sig = signal(perf)
    assert np.array_equal(sig.render(0, 4 * FS), plain.render(0, 4 * FS))  # before the cue: the conversation
    x = sig.render(6 * FS, 10 * FS).astype(np.float64)
    reader, quiet = dbfs_rms(x[:, 0]), dbfs_rms(x[:, 1])
    assert -35.0 < reader < -15.0
    frames = x[: len(x) // 2400 * 2400, 0].reshape(-1, 2400)  # 50 ms
    active = np.mean(20 * np.log10(np.sqrt((frames**2).mean(1)) * math.sqrt(2)) > -45.0)
    assert active > 0.6  # reads on, without the conversation's turns
    assert quiet == pytest.approx(reader + 20 * math.log10(sig.bleed), abs=2.0)  # only the reader's bleed
    perf.set_activity(0, "silent", at=20.0)
    y = sig.render(21 * FS, 5 * FS).astype(np.float64)
    for mic in (0, 1):
        assert dbfs_rms(y[:, mic]) == pytest.approx(-70.0, abs=1.0)  # the noise floor
    # the voice fades within the blend, not before the cue
    z = sig.render(int(4.9 * FS), int(0.1 * FS))
    assert np.array_equal(z, plain.render(int(4.9 * FS), int(0.1 * FS)))


# ---------------------------------------------------------------------- absent


@pytest.mark.parametrize("mode", ["omit", "flag"])
def test_absent_performer_has_no_markers_and_untracked_bones(mode):
    perf = make(occluded=mode)
    perf.set_activity(1, "absent", at=2.0)
    perf.set_activity(1, "conversation", at=4.0)
    f = perf.frame(270, 3.0)
    assert set(f.labeled_markers.model_id.tolist()) == {perf.ids[0]}
    assert f.occluded[1].all() and not f.occluded[0].any()
    assert f.skeletons[0].bones.tracking_valid.all() and not f.skeletons[1].bones.tracking_valid.any()
    assert not f.marker_sets[1].positions.any() and f.marker_sets[0].positions.any()
    assert not f.marker_sets[2].positions[len(MARKER_NAMES) :].any()
    back = perf.frame(450, 5.0)
    assert set(back.labeled_markers.model_id.tolist()) == set(perf.ids) and back.skeletons[1].bones.tracking_valid.all()


# ---------------------------------------------------------------------- faults


def test_fault_spec_keys():
    plan = FaultPlan.parse("mic-dead=2,hand-missing=1:L,hand-missing=Performer2:r,swap-mics")
    assert plan.mic_dead == [2] and plan.hand_missing == [(1, "L"), ("Performer2", "R")] and plan.swap_mics
    for bad in ("mic-dead=3", "hand-missing=1", "hand-missing=1:X", "mic-dead="):
        with pytest.raises(FaultSpecError):
            FaultPlan.parse(bad)
    rig = SimRig(SimConfig(audio="none", pulse_box=False, faults="mic-dead=Performer2,hand-missing=1:R"))
    assert rig.dead_mics == [1] and rig.performers.hand_missing == ((0, "R"),)
    with pytest.raises(ValueError, match="no performer"):
        SimRig(SimConfig(audio="none", pulse_box=False, faults="mic-dead=Nobody"))


def test_hand_missing_hides_one_glove():
    perf = make(hand_missing=[(0, "L")])
    for k in (10, 500, 2000):
        f = perf.frame(k, k / 90)
        seen = {(int(m), int(i) - 1) for m, i in zip(f.labeled_markers.model_id, f.labeled_markers.marker_id)}
        assert not any((1, i) in seen for i in HAND_MARKERS["L"])
        assert all((1, i) in seen for i in HAND_MARKERS["R"]) and all((2, i) in seen for i in HAND_MARKERS["L"])
        assert (1, MARKER_NAMES.index("LWristOut")) in seen  # the suit's wrist markers are not the glove


def test_dead_and_swapped_mics():
    perf = make()
    perf.set_activity(0, "claps", at=1.0)
    clap = perf.claps_between(0, 10)[0]
    n0, n = int(clap.T * FS) - FS, 3 * FS
    normal = signal(perf).render(n0, n)
    dead = signal(perf, dead_mics={1}).render(n0, n)
    assert np.array_equal(dead[:, 0], normal[:, 0])
    assert dbfs_rms(dead[:, 1]) == pytest.approx(-90.0, abs=1.0) and np.abs(dead[:, 1]).max() < 1e-4  # no voice, no clap
    swapped = signal(perf, swap_mics=True).render(n0, n)
    assert np.array_equal(swapped[:, 0], normal[:, 1]) and np.array_equal(swapped[:, 1], normal[:, 0])
    assert np.array_equal(swapped[:, 2], normal[:, 2])  # the sync channel stays
    # a swap shows as the clap reaching "headset1" later than "headset2"
    n_c = int(clap.T * FS) - n0
    assert onset(swapped[n_c:, 1], 0.05) < onset(swapped[n_c:, 0], 0.05)


# ---------------------------------------------------------------------- over the real transport


@pytest.mark.network
def test_sim_activity_command_switches_queries_and_writes_the_truth(tmp_path):
    truth = tmp_path / "truth"
    rig = SimRig(SimConfig(audio="none", pulse_box=False, command_port=0, data_port=free_udp_port(), multicast=False,
                           truth=str(truth), seed=4))  # fmt: skip
    with rig:
        with NatNetClient("127.0.0.1", command_port=rig.motive.command_port, queue_datagrams=False) as client:
            assert client.command("SimActivity,Performer1").text == "conversation"
            now = rig.timeline.time_at_sample(rig.clock.now_samples())
            assert client.command("SimActivity,1,claps").int_value == 0
            assert client.command("SimActivity,2,silent").int_value == 0
            assert client.command("SimActivity,1").text == "claps"
            assert client.command("SimActivity,Performer2").text == "silent"
            assert client.command("SimActivity,3,claps").int_value == 1
            assert client.command("SimActivity,1,dance").int_value == 1
            assert client.command("SimActivity,Nobody").int_value == 1
            start = rig.performers.activities.changes(0)[-1][0]
            assert now < start < now + 0.5
            first = rig.performers.claps_between(0, 1e9)[0]
            deadline = time.monotonic() + 10
            while rig.timeline.time_at_sample(rig.clock.now_samples()) < first.T + 0.2 and time.monotonic() < deadline:
                time.sleep(0.05)
            names = [s.name for s in ModelDefinitions(rig.performers.model_definitions()).skeletons]
    with open(truth / "claps.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and rows[0]["performer"] == names[0] and rows[0]["performer_index"] == "1" and rows[0]["clap"] == "1"
    assert float(rows[0]["genlock_time_s"]) == first.T
    assert float(rows[0]["mic1_travel_s"]) == pytest.approx(first.travel_s[0])
    assert float(rows[0]["mic1_arrival_sample"]) == pytest.approx((first.T + first.travel_s[0]) * 48_000)
    events = [json.loads(line) for line in (truth / "events.jsonl").read_text().splitlines()]
    cues = [(e["performer_index"], e["activity"]) for e in events if e["event"] == "activity"]
    assert cues == [(1, "claps"), (2, "silent")]
    bodies = json.loads((truth / "bodies.json").read_text())
    assert set(bodies) == set(names)
    for p, name in enumerate(names):
        true = rig.performers.bodies[p].bone_lengths()
        assert bodies[name]["bone_lengths"] == pytest.approx(true) and set(bodies[name]["offsets"]) == set(BONE_NAMES)
        assert len(bodies[name]["mic_offset"]) == 3
