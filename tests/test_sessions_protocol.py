"""The session protocol: the shipped default and demo, the topic draw, overrides, take names,
and every mistake reported as ``file:line: key: problem``."""

from __future__ import annotations

import tomllib
import zlib
from pathlib import Path

import pytest

from sessions.protocol import (
    DEFAULT_PROTOCOL,
    DEMO_PROTOCOL,
    CalibrationPlan,
    Phase,
    Protocol,
    ProtocolError,
    Subsession,
    load_protocol,
    parse_protocol,
)
from sessions.topics import DEFAULT_TOPICS, draw_topics, load_topics, topic_key

ROOT = Path(__file__).resolve().parents[1]

BASE = """\
[session]
name = "S01"
seed = 7

[[participants]]
id = "P01"
role = "A"

[[participants]]
id = "P02"
role = "B"

[calibration]
steps = ["rom", "audio", "claps"]
reuse_profiles = true

[[subsessions]]
name = "conversation1"
kind = "conversation"
topics = 3
target_min = 10
max_min = 20

[[subsessions]]
name = "retelling1"
kind = "retelling"
watcher = "A"
video = "story-1"
watch_s = 300
tell_target_s = 240
retell_target_s = 240
"""


def all_topics(p: Protocol) -> list[str]:
    return [t for s in p.subsessions for t in s.topics]


# ---------------------------------------------------------------------------- shipped files


def test_default_is_the_papers_session():
    p = load_protocol()
    assert p.source == str(DEFAULT_PROTOCOL) and p.session == "S01"
    assert [(x.id, x.role, x.asset, x.channel) for x in p.participants] == [
        ("P01", "A", "Performer1", 1), ("P02", "B", "Performer2", 2)]  # fmt: skip
    assert p.calibration == CalibrationPlan(("rom", "audio", "claps"), True)
    assert [s.kind for s in p.subsessions] == ["conversation"] * 3 + ["retelling"] * 2
    assert 4 <= len(p.subsessions) <= 6
    for sub in p.subsessions[:3]:
        assert 2 <= len(sub.topics) <= 3 and sub.watcher is None
        (talk,) = sub.phases
        assert (talk.name, talk.record, talk.target_s, talk.max_s, talk.take_role) == ("talk", True, 600.0, 1200.0, "pair")
        assert "target 10 min, at most 20" in talk.instructions
    assert [s.watcher for s in p.subsessions[3:]] == ["P01", "P02"]
    for sub in p.subsessions[3:]:
        assert [ph.name for ph in sub.phases] == ["watch", "tell", "retell"]
        assert [ph.target_s for ph in sub.phases] == [300.0, 240.0, 240.0]
        assert sub.topics == ()
    assert p.seed == zlib.crc32(b"S01")


def test_demo_fits_three_minutes():
    p = load_protocol(DEMO_PROTOCOL)
    assert p.session == "demo" and p.calibration.steps == ("rom", "audio", "claps") and p.calibration.rom == "quick"
    conv, ret = p.subsessions
    assert len(conv.topics) == 2 and conv.phases[0].target_s == 10.0
    assert ret.watcher == "P01" and [ph.target_s for ph in ret.phases] == [2.0, 6.0, 5.0]
    assert sum(ph.target_s for _, ph in p.steps()) < 60


def test_the_rom_videos_are_the_calibration_routines():
    from calibration.routine import ROM_VIDEOS, calibration_steps
    from sessions.protocol import ROM_VIDEOS as NAMES

    assert tuple(ROM_VIDEOS) == NAMES
    quick = calibration_steps(("rom", "claps"), rom="quick")
    assert [s.name for s in quick] == ["rom", "claps"] and quick[0].cues[-1][1] == "rom-quick" and quick[0].seconds < 30


def test_package_data_ships_the_data_files():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "data/*" in data["tool"]["setuptools"]["package-data"]["sessions"]
    assert DEFAULT_PROTOCOL.parent == DEFAULT_TOPICS.parent == ROOT / "sessions" / "data"


def test_shipped_topics():
    topics = load_topics()
    assert 50 <= len(topics) <= 80
    assert len({topic_key(t) for t in topics}) == len(topics)
    assert all(t == t.strip() and not t.startswith("#") for t in topics)


# ---------------------------------------------------------------------------- phases and take names


def test_retelling_phases_name_who_does_what():
    p = parse_protocol(BASE)
    ret = p.subsessions[1]
    watch, tell, retell = ret.phases
    assert (watch.record, watch.outside, watch.speaker, watch.listener, watch.video, watch.take_role) == (
        False, "P02", None, None, "story-1", "")  # fmt: skip
    assert (tell.speaker, tell.listener, tell.outside, tell.take_role, tell.video) == ("P01", "P02", None, "P01", None)
    assert (retell.speaker, retell.listener, retell.take_role) == ("P02", "P01", "P02")
    assert watch.instructions == "P02 waits outside the room. P01 watches the video 'story-1' (5 min)."
    assert tell.instructions.startswith("P02 comes back in. P01 tells P02 the story; P02 may interrupt to ask")
    assert retell.instructions.startswith("P02 retells the story to P01; P01 may correct")


def test_talk_instructions_list_the_topics():
    p = parse_protocol(BASE.replace("topics = 3", 'topics = ["the weather", "lunch"]'))
    assert p.subsessions[0].phases[0].instructions == (
        "P01 and P02: talk about: the weather; lunch. Drift freely; the conversation ends when it ends "
        "naturally (target 10 min, at most 20).")  # fmt: skip


def test_take_names_and_steps():
    p = parse_protocol(BASE)
    names = [p.take_name(s, ph) for s, ph in p.steps()]
    assert names == ["conversation1-talk-pair", "retelling1-watch", "retelling1-tell-P01", "retelling1-retell-P02"]
    assert [ph.name for _, ph in p.steps()] == ["talk", "watch", "tell", "retell"]


def test_participant_by_id_or_role():
    p = parse_protocol(BASE)
    assert p.participant("P02") is p.participant("B") is p.participants[1]
    with pytest.raises(KeyError, match="no participant 'P09' in session S01"):
        p.participant("P09")


def test_subsession_phases_are_in_order():
    talk = parse_protocol(BASE).subsessions[0].phases[0]
    watch, tell, retell = parse_protocol(BASE).subsessions[1].phases
    with pytest.raises(ProtocolError, match="watch, tell, retell in this order"):
        Subsession("r", "retelling", (), (watch, retell, tell), "P01")
    with pytest.raises(ProtocolError, match="unknown kind"):
        Subsession("r", "chat", (), (talk,), None)
    assert isinstance(talk, Phase)


# ---------------------------------------------------------------------------- topics


def test_topics_drawn_without_repeats_and_by_seed():
    a = load_protocol(seed=11)
    assert len(all_topics(a)) == len({topic_key(t) for t in all_topics(a)}) == 8
    assert set(all_topics(a)) <= set(load_topics())
    assert [s.topics for s in load_protocol(seed=11).subsessions] == [s.topics for s in a.subsessions]
    assert all_topics(load_protocol(seed=12)) != all_topics(a)
    assert a.seed == 11


def test_seed_from_file_else_from_session_name():
    assert parse_protocol(BASE).seed == 7
    no_seed = BASE.replace("seed = 7\n", "")
    assert parse_protocol(no_seed).seed == zlib.crc32(b"S01")
    assert parse_protocol(no_seed, session="S02").seed == zlib.crc32(b"S02")
    assert parse_protocol(BASE, session="S02").seed == 7


def test_draw_topics_function():
    topics = [f"topic {i}" for i in range(10)]
    drawn = draw_topics(topics, [3, 2, 3], seed=1)
    assert [len(t) for t in drawn] == [3, 2, 3]
    flat = [t for d in drawn for t in d]
    assert len(set(flat)) == 8 and set(flat) <= set(topics)
    assert drawn == draw_topics(topics, [3, 2, 3], seed=1) != draw_topics(topics, [3, 2, 3], seed=2)
    assert len(set(t for d in draw_topics(["x", "X ", "y"], [1, 1], seed=0) for t in d)) == 2
    with pytest.raises(ProtocolError, match="has 10 distinct topics; the session needs 11"):
        draw_topics(topics, [3, 3, 3, 2], seed=1)


def test_explicit_topics_are_kept_and_never_drawn_again(tmp_path):
    (tmp_path / "few.txt").write_text("# three\nlunch\nthe weather\n\nweekends\n")
    text = BASE.replace('seed = 7\n', 'seed = 7\ntopics = "few.txt"\n').replace("topics = 3", 'topics = ["Lunch"]')
    text += '[[subsessions]]\nname = "conversation2"\nkind = "conversation"\ntopics = 2\n'
    for seed in range(20):
        p = parse_protocol(text, base_dir=tmp_path, seed=seed)
        assert p.subsessions[0].topics == ("Lunch",)
        assert sorted(p.subsessions[2].topics) == ["the weather", "weekends"]


def test_topic_file_relative_to_the_protocol(tmp_path):
    (tmp_path / "mine.txt").write_text("one\ntwo\nthree\n")
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace('seed = 7\n', 'topics = "mine.txt"\n'))
    assert sorted(load_protocol(path).subsessions[0].topics) == ["one", "three", "two"]


def test_topics_file_duplicate_names_its_line(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("# list\nfood\n\ntravel\n  Food  \n")
    with pytest.raises(ProtocolError) as err:
        load_topics(path)
    assert (err.value.path, err.value.line) == (str(path), 5)
    assert str(err.value) == f"{path}:5: duplicate topic 'Food' (first on line 2)"


def test_topics_file_line_too_long_names_its_line(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("food\n" + "x" * 201 + "\n")
    with pytest.raises(ProtocolError) as err:
        load_topics(path)
    assert str(err.value) == f"{path}:2: a topic of 201 characters: at most 200, one topic a line"


def test_topics_file_without_topics(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("# nothing yet\n\n   \n")
    with pytest.raises(ProtocolError) as err:
        load_topics(path)
    assert err.value.line is None and str(err.value) == f"{path}: no topics (only blank lines and # comments)"


def test_topics_file_blank_lines_and_comments_ignored(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("\n# c\nfood   and  drink\n\n\t\n# d\ntravel\n")
    assert load_topics(path) == ["food and drink", "travel"]


# ---------------------------------------------------------------------------- overrides


def test_overrides():
    p = load_protocol(session="S07", participants={"A": "P13", "B": "P14"}, seed=3)
    assert (p.session, p.seed, [x.id for x in p.participants]) == ("S07", 3, ["P13", "P14"])
    assert [s.watcher for s in p.subsessions if s.kind == "retelling"] == ["P13", "P14"]
    assert "P13 and P14: talk about" in p.subsessions[0].phases[0].instructions
    assert p.take_name(p.subsessions[3], p.subsessions[3].phases[1]) == "retelling1-tell-P13"
    assert [x.id for x in load_protocol(participants={"B": "P09"}).participants] == ["P01", "P09"]


def test_watcher_by_file_id_follows_the_role_through_overrides():
    text = BASE.replace('watcher = "A"', 'watcher = "P01"')
    p = parse_protocol(text, participants={"A": "P02", "B": "P01"})  # the ids swap; the watcher stays role A
    assert p.subsessions[1].watcher == "P02" == p.participant("A").id


@pytest.mark.parametrize("overrides, key, fragment", [
    ({"session": "bad name"}, "session", "invalid session name"),
    ({"participants": {"C": "P07"}}, "participants", "unknown role 'C'"),
    ({"participants": {"A": "P/7"}}, "participants", "invalid participant name"),
    ({"seed": -1}, "session.seed", "expected an integer >= 0"),
    ({"seed": 2**64}, "session.seed", "<= 9223372036854775807"),
])  # fmt: skip
def test_bad_overrides(overrides, key, fragment):
    with pytest.raises(ProtocolError) as err:
        load_protocol(**overrides)
    assert err.value.key == key and fragment in err.value.message and str(err.value).startswith(f"{key}: override")


def test_override_that_duplicates_an_id_names_the_file_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE)
    with pytest.raises(ProtocolError) as err:
        load_protocol(path, participants={"A": "P02"})
    assert str(err.value).startswith(f"{path}:10: participants[1].id: 'P02' is also the other participant's id (after the override)")


def test_session_name_may_come_from_the_override_only():
    p = parse_protocol(BASE.replace('name = "S01"\n', ""), session="S03")
    assert p.session == "S03"


def test_durations_in_minutes_or_seconds():
    p = parse_protocol(BASE.replace("target_min = 10\nmax_min = 20", "target_s = 450\nmax_s = 900"))
    talk = p.subsessions[0].phases[0]
    assert (talk.target_s, talk.max_s) == (450.0, 900.0)
    assert "target 450 s, at most 15 min" in talk.instructions
    p = parse_protocol(BASE.replace("watch_s = 300", "watch_min = 5.5\nwatch_max_min = 6"))
    assert (p.subsessions[1].phases[0].target_s, p.subsessions[1].phases[0].max_s) == (330.0, 360.0)


def test_defaults_when_the_file_is_terse():
    text = '[[participants]]\nid = "X"\nrole = "B"\n[[participants]]\nid = "Y"\nrole = "A"\n'
    text += '[[subsessions]]\nname = "c"\nkind = "conversation"\n'
    text += '[[subsessions]]\nname = "r"\nkind = "retelling"\nwatcher = "B"\nvideo = "v"\n'
    p = parse_protocol(text, session="S09")
    assert [(x.id, x.role, x.asset, x.channel) for x in p.participants] == [
        ("Y", "A", "Performer1", 1), ("X", "B", "Performer2", 2)]  # fmt: skip
    assert p.calibration == CalibrationPlan(("rom", "audio", "claps"), True)
    assert len(p.subsessions[0].topics) == 2 and p.subsessions[0].phases[0].target_s == 600.0
    assert p.subsessions[0].phases[0].max_s is None
    assert [ph.target_s for ph in p.subsessions[1].phases] == [300.0, 240.0, 240.0]
    assert p.subsessions[1].watcher == "X"
    assert parse_protocol(BASE.replace('["rom", "audio", "claps"]', "[]")).calibration.steps == ()


# ---------------------------------------------------------------------------- every mistake, with its line

# (id, text in BASE, its replacement with "# <-" on the line the error must name, key, fragment)
ERRORS = [
    ("unknown-section", "[calibration]", "[calibrations]  # <-", "calibrations", "unknown section"),
    ("unknown-session-key", 'seed = 7', 'seed = 7\nsead = 8  # <-', "session.sead", "unknown key"),
    ("session-name", 'name = "S01"', 'name = "S 01"  # <-', "session.name", "invalid session name"),
    ("session-seed-type", 'seed = 7', 'seed = "7"  # <-', "session.seed", "expected an integer"),
    ("session-seed-negative", 'seed = 7', 'seed = -7  # <-', "session.seed", ">= 0"),
    ("participant-id", 'id = "P02"', 'id = "P02!"  # <-', "participants[1].id", "invalid participant name"),
    ("participant-key", 'id = "P02"', 'id = "P02"\nrol = "B"  # <-', "participants[1].rol", "unknown key"),
    ("participant-missing-id", '[[participants]]\nid = "P02"\n', '[[participants]]  # <-\n', "participants[1]", "missing id"),
    ("participants-one", '[[participants]]\nid = "P02"\nrole = "B"\n', "", "participants", "exactly two"),
    ("participants-three", '[calibration]', '[[participants]]\nid = "P03"\nrole = "B"\n[calibration]',
     "participants", "got 3"),
    ("role-unknown", 'role = "B"', 'role = "C"  # <-', "participants[1].role", "unknown role 'C'"),
    ("role-twice", 'role = "B"', 'role = "A"  # <-', "participants[1].role", "role A is taken"),
    ("id-twice", 'id = "P02"', 'id = "P01"  # <-', "participants[1].id", "'P01' is also the other participant's id"),
    ("id-is-a-role", 'id = "P02"', 'id = "A"  # <-', "participants[1].id", "is the other participant's role"),
    ("channel-twice", 'role = "B"', 'role = "B"\nchannel = 1  # <-', "participants[1].channel", "channel 1 is also"),
    ("channel-twice-by-default", 'role = "A"', 'role = "A"\nchannel = 2', "participants[1].channel", "channel 2 is also"),
    ("channel-zero", 'role = "A"', 'role = "A"\nchannel = 0  # <-', "participants[0].channel", "1-based"),
    ("channel-huge", 'role = "A"', 'role = "A"\nchannel = 99999999999  # <-', "participants[0].channel",
     "expected a 1-based input channel from 1 to 256, got 99999999999"),
    ("channel-257", 'role = "B"', 'role = "B"\nchannel = 257  # <-', "participants[1].channel", "from 1 to 256"),
    ("asset-path", 'role = "A"', 'role = "A"\nasset = "../../x"  # <-', "participants[0].asset",
     "invalid Motive skeleton asset name '../../x': it contains '.', '/'"),
    ("asset-empty", 'role = "A"', 'role = "A"\nasset = ""  # <-', "participants[0].asset", "it is empty"),
    ("asset-type", 'role = "A"', 'role = "A"\nasset = 1  # <-', "participants[0].asset", "expected a string"),
    ("asset-twice", 'role = "B"', 'role = "B"\nasset = "Performer1"  # <-', "participants[1].asset",
     "'Performer1' is also the other participant's skeleton"),
    ("session-seed-huge", 'seed = 7', 'seed = 99999999999999999999  # <-', "session.seed", "<= 9223372036854775807"),
    ("video-path", 'video = "story-1"', 'video = "../../../etc/passwd"  # <-', "subsessions[1].video",
     "invalid video cue name '../../../etc/passwd': it contains '.', '/'"),
    ("video-type", 'video = "story-1"', 'video = 1  # <-', "subsessions[1].video", "expected a string"),
    ("duration-huge", "target_min = 10", "target_s = 1e308  # <-", "subsessions[0].target_s",
     "1e+308 is 2.78e+304 hours: a phase lasts at most 4 hours (14400 s)"),
    ("duration-inf", "target_min = 10", "target_s = inf  # <-", "subsessions[0].target_s", "expected a number, got float inf"),
    ("duration-hours-in-min", "watch_s = 300", "watch_min = 241  # <-", "subsessions[1].watch_min", "at most 4 hours"),
    ("max-huge", "max_min = 20", "max_s = 1e300  # <-", "subsessions[0].max_s", "at most 4 hours"),
    ("calibration-step", '["rom", "audio", "claps"]', '["rom", "audio", "clap"]  # <-', "calibration.steps", "unknown step 'clap'"),
    ("calibration-order", '["rom", "audio", "claps"]', '["claps", "audio"]  # <-', "calibration.steps", "in the order"),
    ("calibration-reuse", 'reuse_profiles = true', 'reuse_profiles = "yes"  # <-', "calibration.reuse_profiles", "boolean"),
    ("calibration-rom", 'reuse_profiles = true', 'reuse_profiles = true\nrom = "short"  # <-', "calibration.rom",
     "unknown ROM video 'short' (accepted: full, quick)"),
    ("kind-unknown", 'kind = "retelling"', 'kind = "retell"  # <-', "subsessions[1].kind", "unknown kind 'retell'"),
    ("kind-missing", '[[subsessions]]\nname = "retelling1"\nkind = "retelling"\n', '[[subsessions]]  # <-\nname = "retelling1"\n',
     "subsessions[1]", "missing kind"),
    ("name-missing", '\nname = "conversation1"\n', '  # <-\n', "subsessions[0]", "missing name"),
    ("subsession-name", 'name = "retelling1"', 'name = "retelling 1"  # <-', "subsessions[1].name", "invalid subsession name"),
    ("subsession-name-twice", 'name = "retelling1"', 'name = "conversation1"  # <-', "subsessions[1].name",
     "'conversation1' is also subsessions[0]"),
    ("take-name-too-long", 'name = "retelling1"', f'name = "{"r" * 58}"  # <-', "subsessions[1].name", "tell take's name"),
    ("retelling-key-in-conversation", "topics = 3", 'topics = 3\nwatcher = "A"  # <-', "subsessions[0].watcher",
     "unknown key for a conversation"),
    ("unknown-subsession-key", "watch_s = 300", "watch_s = 300\nwatch_for = 3  # <-", "subsessions[1].watch_for",
     "unknown key for a retelling"),
    ("subtable-in-an-entry", "retell_target_s = 240\n", "retell_target_s = 240\n[subsessions.extra]  # <-\nx = 1\n",
     "subsessions[1].extra", "unknown key"),
    ("watcher-unknown", 'watcher = "A"', 'watcher = "P09"  # <-', "subsessions[1].watcher",
     "'P09' is neither a role (A, B) nor a participant id (P01, P02)"),
    ("watcher-missing", 'watcher = "A"\n', '', "subsessions[1]", "missing watcher"),
    ("video-empty", 'video = "story-1"', 'video = ""  # <-', "subsessions[1].video", "empty"),
    ("topics-count-high", "topics = 3", "topics = 4  # <-", "subsessions[0].topics", "draw 2 or 3 topics, not 4"),
    ("topics-count-low", "topics = 3", "topics = 1  # <-", "subsessions[0].topics", "draw 2 or 3 topics, not 1"),
    ("topics-empty-string", "topics = 3", 'topics = ["lunch", " "]  # <-', "subsessions[0].topics", "non-empty"),
    ("topics-empty-list", "topics = 3", "topics = []  # <-", "subsessions[0].topics", "1 to 3"),
    ("topics-twice", "topics = 3", 'topics = ["lunch", "Lunch"]  # <-', "subsessions[0].topics", "listed twice"),
    ("topics-type", "topics = 3", "topics = 2.5  # <-", "subsessions[0].topics", "expected 2 or 3"),
    ("duration-zero", "target_min = 10", "target_min = 0  # <-", "subsessions[0].target_min", "duration > 0"),
    ("duration-negative", "tell_target_s = 240", "tell_target_s = -1  # <-", "subsessions[1].tell_target_s", "duration > 0"),
    ("duration-type", "watch_s = 300", 'watch_s = "5 min"  # <-', "subsessions[1].watch_s", "expected a number"),
    ("duration-nan", "watch_s = 300", "watch_s = nan  # <-", "subsessions[1].watch_s", "expected a number"),
    ("duration-twice", "max_min = 20", "max_min = 20\nmax_s = 1200  # <-", "subsessions[0].max_s", "not both"),
    ("target-above-max", "max_min = 20", "max_min = 5  # <-", "subsessions[0].max_min", "before the target"),
    ("retell-target-above-max", "retell_target_s = 240", "retell_target_s = 240\nretell_max_s = 100  # <-",
     "subsessions[1].retell_max_s", "before the target"),
    ("too-many-subsessions", "[[subsessions]]\nname = \"conversation1\"",
     "".join(f'[[subsessions]]\nname = "c{i}"\nkind = "conversation"\n' for i in range(8)).replace(
         "[[subsessions]]", "[[subsessions]]  # <-", 1) + "[[subsessions]]\nname = \"conversation1\"",
     "subsessions", "expected 1 to 8 subsessions, got 10"),
    # the hostile campaign (bench/hostile_campaign.py): a 1 MB "topic" went into every take's protocol step
    ("topic-too-long", "topics = 3", 'topics = ["' + "t" * 201 + '"]  # <-', "subsessions[0].topics",
     "topic 1 has 201 characters: at most 200"),
]  # fmt: skip


@pytest.mark.parametrize("old, new, key, fragment", [pytest.param(*e[1:], id=e[0]) for e in ERRORS])
def test_every_error_names_file_line_and_key(tmp_path, old, new, key, fragment):
    assert old in BASE
    text = BASE.replace(old, new, 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    marked = [n for n, line in enumerate(text.splitlines(), start=1) if "# <-" in line]
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    e = err.value
    line = marked[0] if marked else e.line
    assert (e.path, e.line, e.key) == (str(path), line, key)
    assert str(e).startswith(f"{path}:{line}: {key}: ")
    assert fragment in e.message


# The cases above without a "# <-": the line they must name, spelled out.
FIXED_LINES = {"participants-one": 5, "participants-three": 5, "channel-twice-by-default": 10, "watcher-missing": 24}


@pytest.mark.parametrize("case", sorted(FIXED_LINES))
def test_lines_of_errors_on_defaulted_keys(tmp_path, case):
    _, old, new, key, _ = next(e for e in ERRORS if e[0] == case)
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace(old, new, 1))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert (err.value.line, err.value.key) == (FIXED_LINES[case], key)


def test_syntax_error_keeps_tomllib_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace("topics = 3", "topics = 3 3"))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert (err.value.path, err.value.line, err.value.key) == (str(path), 20, None)
    assert str(err.value).startswith(f"{path}:20: TOML syntax: ")


def test_missing_sections_have_no_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(BASE.split("[[subsessions]]")[0])
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == f"{path}: missing [[subsessions]] (1 to 8)"
    path.write_text(BASE.replace('name = "S01"\n', ""))
    with pytest.raises(ProtocolError, match=r"bad.toml:1: session: missing name \(or pass session="):
        load_protocol(path)


def test_unreadable_file(tmp_path):
    with pytest.raises(ProtocolError) as err:
        load_protocol(tmp_path / "nope.toml")
    assert err.value.line is None and str(err.value).startswith(f"{tmp_path / 'nope.toml'}: cannot read")


def test_topic_list_too_short_names_the_session_topics_line(tmp_path):
    (tmp_path / "two.txt").write_text("lunch\nweekends\n")
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("seed = 7\n", 'seed = 7\ntopics = "two.txt"\n'))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == f"{path}:4: session.topics: the topic list has 2 distinct topics; the session needs 3"


def test_missing_topic_list_names_the_session_topics_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("seed = 7\n", 'seed = 7\ntopics = "gone.txt"\n'))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value).startswith(f"{path}:4: session.topics: {tmp_path / 'gone.txt'}: cannot read the topic list")


def test_bad_line_in_a_topic_list_names_the_list(tmp_path):
    (tmp_path / "dup.txt").write_text("lunch\nweekends\nlunch\n")
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("seed = 7\n", 'seed = 7\ntopics = "dup.txt"\n'))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == f"{tmp_path / 'dup.txt'}:3: duplicate topic 'lunch' (first on line 1)"


def test_explicit_topic_repeated_across_conversations(tmp_path):
    path = tmp_path / "s.toml"
    text = BASE.replace("topics = 3", 'topics = ["lunch"]')
    text += '[[subsessions]]\nname = "conversation2"\nkind = "conversation"\ntopics = ["LUNCH"]\n'
    path.write_text(text)
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == f"{path}:35: subsessions[2].topics: topic 'LUNCH' is listed also in subsessions[0]"


def test_special_files_and_deep_nesting_are_clear_errors(tmp_path):
    from sessions.protocol import ProtocolError, load_protocol, parse_protocol

    for special in ("/dev/zero", str(tmp_path)):
        with pytest.raises(ProtocolError, match="cannot read"):
            load_protocol(special)
    with pytest.raises(ProtocolError, match="nested too deep"):
        parse_protocol("x = " + "[" * 5000 + "]" * 5000 + "\n")
    text = (ROOT / "sessions" / "data" / "default.toml").read_text()
    import os

    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "lists").mkdir()
    (tmp_path / "zero").symlink_to("/dev/zero")  # under the folder by name, /dev/zero after the symlink
    for topics in ("fifo", "lists"):  # a topic list that never ends, or is no file
        with pytest.raises(ProtocolError, match="cannot read the topic list"):
            parse_protocol(text.replace('[session]\n', f'[session]\ntopics = "{topics}"\n', 1), session="S01", base_dir=tmp_path)
    for topics in ("/dev/zero", "zero", "."):
        with pytest.raises(ProtocolError, match="must lie under|cannot read the topic list"):
            parse_protocol(text.replace('[session]\n', f'[session]\ntopics = "{topics}"\n', 1), session="S01", base_dir=tmp_path)


# ---------------------------------------------------------------------------- files a protocol names


def _with_topics(tmp_path: Path, topics: str) -> Path:
    folder = tmp_path / "protocols"
    folder.mkdir(exist_ok=True)
    path = folder / "s.toml"
    path.write_text(BASE.replace("seed = 7\n", f'seed = 7\ntopics = "{topics}"\n'))
    return path


@pytest.mark.parametrize("topics", ["/etc/passwd", "/etc/shadow", "../outside.txt", "~/topics.txt"])
def test_topic_list_outside_the_protocols_folder_is_refused(tmp_path, monkeypatch, topics):
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "outside.txt").write_text("lunch\nweekends\ntravel\n")
    (tmp_path / "topics.txt").write_text("lunch\nweekends\ntravel\n")
    path = _with_topics(tmp_path, topics)
    folder = path.parent.resolve()
    real = Path(topics).expanduser() if topics[0] in "/~" else (folder / topics).resolve()
    resolved = "" if str(real) == topics else f" (that is {real})"
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == (f"{path}:4: session.topics: {topics!r}{resolved}: a topic list must lie under {folder}, "
                              "the protocol's folder")  # fmt: skip


def test_a_symlink_out_of_the_folder_is_refused_and_one_within_it_is_fine(tmp_path):
    (tmp_path / "elsewhere.txt").write_text("lunch\nweekends\ntravel\n")
    path = _with_topics(tmp_path, "escape.txt")
    folder = path.parent.resolve()
    (folder / "escape.txt").symlink_to(tmp_path / "elsewhere.txt")
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value) == (f"{path}:4: session.topics: 'escape.txt' (that is {(tmp_path / 'elsewhere.txt').resolve()}): "
                              f"a topic list must lie under {folder}, the protocol's folder")  # fmt: skip
    (folder / "escape.txt").unlink()
    (folder / "escape.txt").symlink_to("/etc/passwd")
    with pytest.raises(ProtocolError, match=r"s\.toml:4: session\.topics: 'escape\.txt' \(that is /etc/passwd\): a topic list must lie under"):
        load_protocol(path)
    (folder / "escape.txt").unlink()
    (folder / "lists").mkdir()
    (folder / "lists" / "real.txt").write_text("lunch\nweekends\ntravel\n")
    (folder / "escape.txt").symlink_to(folder / "lists" / "real.txt")
    assert sorted(load_protocol(path).subsessions[0].topics) == ["lunch", "travel", "weekends"]


def test_parse_protocol_keeps_topic_lists_under_base_dir(tmp_path):
    text = BASE.replace("seed = 7\n", 'seed = 7\ntopics = "/etc/passwd"\n')
    with pytest.raises(ProtocolError) as err:
        parse_protocol(text, source="s.toml", base_dir=tmp_path)
    assert str(err.value) == f"s.toml:4: session.topics: '/etc/passwd': a topic list must lie under {tmp_path.resolve()}, the protocol's folder"


def test_a_named_topic_list_is_read_with_its_limit_even_when_nothing_is_drawn(tmp_path):
    from sessions.topics import TOPICS_LIMIT

    path = _with_topics(tmp_path, "big.txt")
    path.write_text(path.read_text().replace("topics = 3", 'topics = ["lunch"]'))  # every topic explicit
    (path.parent / "big.txt").write_text("x" * (TOPICS_LIMIT + 1))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert str(err.value).startswith(f"{path}:4: session.topics: {path.parent.resolve() / 'big.txt'}: cannot read the topic list: "
                                     f"it is larger than {TOPICS_LIMIT} bytes")  # fmt: skip


def test_every_shipped_protocol_loads():
    for path in sorted((ROOT / "sessions" / "data").glob("*.toml")):
        assert load_protocol(path).subsessions, path
    assert load_protocol(DEMO_PROTOCOL, session="demo-20240101-120000").session == "demo-20240101-120000"  # as `rig demo` loads it
