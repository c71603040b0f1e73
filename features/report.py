"""The take report: one static HTML page per take, an index per session, for the operator to look at.

::

    from features.report import write_take_report, write_session_report
    page = write_take_report("takes/S01/T003", "takes/reports/S01")      # → takes/reports/S01/T003.html
    index = write_session_report("takes/S01", "takes/reports/S01")       # every take's page and index.html

``rig report TAKE|SESSION`` runs these; ``rig record`` and ``rig session run`` write the page of
every take they finalize. Each page stands alone (plots are PNGs inlined as ``data:`` URIs,
drawn with matplotlib's Agg canvas, no display needed) and says:

* the verdict, the method and the bound of the sync map, the frames mapped, the warnings;
* the sync residuals over time: each mapped frame's audio position less the straight line
  of its audio segment (µs), and the pulse box's pulses against the pulse grid (their
  arrival on the host clock, through the frames' mid-exposure, less their counted place);
* the timeline of the take: frames mapped and not, audio gaps, Motive restarts, device
  faults (xruns, disconnects) and the operator's marks;
* each headset's level over time (dBFS, 100 ms windows) and its bleed (the median level,
  relative to the other headset's, over the other's loudest tenth: how much of the other
  voice it carries);
* skeleton snapshots (front and side) of each performer at a few frames;
* each participant's calibration: the profile's skeleton, audio levels and clap latency.

The page checks itself when it loads: ``<body data-images="ok N">`` once every image has
decoded (``bad K of N`` otherwise), for a browser-driven test or an operator's eye.
"""

from __future__ import annotations

import base64
import html
import io
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_take_report", "write_session_report", "REPORTS_DIR"]

log = logging.getLogger(__name__)

REPORTS_DIR = "reports"  # <root>/reports/<session>/<take>.html
LEVEL_WINDOW_S = 0.1
SNAPSHOTS = 3

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.1em; margin-top: 1.6em; }
table { border-collapse: collapse; } td, th { padding: 2px 10px; border-bottom: 1px solid #ddd; text-align: left; }
.locked { color: #1a7f37; } .degraded { color: #9a6700; } .unlocked, .failed { color: #cf222e; }
img { max-width: 100%; } ul.warn li { color: #9a6700; }
"""
_CHECK = """
<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !i.complete || i.naturalWidth === 0; }).length;
  document.body.dataset.images = bad ? "bad " + bad + " of " + imgs.length : "ok " + imgs.length;
});
</script>
"""


def _png(fig) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(w: float = 10.0, h: float = 3.2):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def _img(src: str, alt: str) -> str:
    return f'<img src="{src}" alt="{html.escape(alt)}">'


def _esc(value: Any) -> str:
    return html.escape(str(value))


# ---------------------------------------------------------------------------- the parts of a page


def _residuals_plot(take) -> str | None:
    """Each mapped frame's audio position less its audio segment's straight line on genlock time, in µs."""
    sync = take.sync
    a, t, seg = sync.audio_sample, sync.genlock_time, sync.audio_segment
    ok = np.isfinite(a) & np.isfinite(t)
    if ok.sum() < 3:
        return None
    fig = _figure()
    ax = fig.subplots()
    for s in np.unique(seg[ok]):
        m = ok & (seg == s)
        if m.sum() < 3:
            continue
        fit = np.polyfit(t[m], a[m], 1)
        ax.plot(t[m], (a[m] - np.polyval(fit, t[m])) / sync.sample_rate * 1e6, ".", ms=2, label=f"audio segment {s}")
    ax.set_xlabel("genlock time (s)")
    ax.set_ylabel("residual (µs)")
    ax.set_title(f"sync map: audio position less its line, per segment (bound {sync.bound_s * 1e6:.3g} µs)")
    ax.legend(loc="upper right", fontsize=8)
    return _img(_png(fig), "sync residuals")


def _pulse_plot(take, clock) -> str | None:
    """The pulse box's pulses against the grid: host-time place less counted place, in ms."""
    from rig.store.layout import PULSE_DIR, PULSE_LOG, TakeLayout
    from rig.take.logs import read_pulse_log
    from rig.take.manifest import Manifest

    found = TakeLayout(take.path).segments(PULSE_DIR, PULSE_LOG)
    pulses = read_pulse_log(found, []) if found else None
    if pulses is None or len(pulses.index) < 3 or clock.fit is None:
        return None
    period = Manifest(take.manifest).rates.pulse_divider / float(take.fps)
    host = np.asarray(clock.genlock(np.asarray(pulses.host_ns, np.int64)), float)
    counted = (np.asarray(pulses.index, np.int64) - int(pulses.index[0])) * period
    off = host - counted
    off = off - np.round(np.nanmedian(off) / period) * period
    fig = _figure()
    ax = fig.subplots()
    ax.plot(counted + np.nanmedian(host - counted), off * 1e3, ".", ms=2)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("genlock time (s)")
    ax.set_ylabel("arrival less grid (ms)")
    ax.set_title("pulse box: each pulse's serial line on the host clock against the pulse grid")
    return _img(_png(fig), "pulse grid")


def _timeline_plot(take, clock) -> str:
    """Frames mapped or not over genlock time, with gaps, restarts, faults and marks."""
    from rig.take.journal import read_events

    sync = take.sync
    fig = _figure(10, 2.6)
    ax = fig.subplots()
    t = sync.genlock_time
    mapped = np.isfinite(sync.audio_sample)
    ok = np.isfinite(t)
    ax.plot(t[ok & mapped], np.ones((ok & mapped).sum()), "|", color="tab:green", ms=8, label="frame mapped")
    ax.plot(t[ok & ~mapped], np.zeros((ok & ~mapped).sum()), "|", color="tab:red", ms=8, label="frame not mapped")
    for row in np.flatnonzero(np.diff(sync.mocap_segment) != 0) + 1:
        if np.isfinite(t[row]):
            ax.axvline(t[row], color="tab:purple", lw=1.5, label="Motive restart")
    events = [e for e in read_events(take.path) if isinstance(e.get("host_ns"), int)]
    if events and clock.fit is not None:
        times = clock.genlock([e["host_ns"] for e in events])
        for e, when in zip(events, np.atleast_1d(times)):
            if not np.isfinite(when):
                continue
            if e.get("kind") == "device_fault":
                ax.axvline(when, color="tab:orange", lw=1, ls="--", label="device fault")
                ax.text(when, 1.25, str(e.get("fault", "")), fontsize=7, rotation=90, va="bottom")
            elif e.get("kind") == "mark":
                ax.axvline(when, color="tab:blue", lw=1, ls=":", label="mark")
                ax.text(when, -0.4, str(e.get("label", "")), fontsize=7, rotation=90, va="top")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), loc="upper right", fontsize=7, ncol=3)
    ax.set_ylim(-1.2, 2.4)
    ax.set_yticks([])
    ax.set_xlabel("genlock time (s)")
    ax.set_title("the take: frames, gaps, restarts, faults, marks")
    return _img(_png(fig), "timeline")


def _levels(take) -> tuple[str | None, dict[str, float]]:
    """Each headset's level over time, and its bleed (dB) relative to the other's loud windows."""
    if not take.has_audio or not take.cast:
        return None, {}
    w = max(1, int(LEVEL_WINDOW_S * take.sample_rate))
    levels = {}
    for who in take.cast:
        x = np.asarray(take.audio(who), np.float64)
        n = len(x) // w
        if n < 2:
            continue
        rms = np.sqrt(np.mean(x[: n * w].reshape(n, w) ** 2, axis=1))
        levels[who] = 20 * np.log10(np.maximum(rms, 1e-9))
    if not levels:
        return None, {}
    fig = _figure()
    ax = fig.subplots()
    for who, lv in levels.items():
        ax.plot(np.arange(len(lv)) * LEVEL_WINDOW_S, lv, lw=0.8, label=who)
    ax.set_xlabel("audio time (s)")
    ax.set_ylabel("level (dBFS)")
    ax.set_title("headset levels (100 ms RMS)")
    ax.legend(loc="upper right", fontsize=8)
    bleed = {}
    names = list(levels)
    for a, b in zip(names, names[1:] + names[:1]):
        if a == b:
            continue
        la, lb = levels[a], levels[b]
        n = min(len(la), len(lb))
        loud = lb[:n] >= np.quantile(lb[:n], 0.9)
        if loud.any():
            bleed[a] = float(np.median(la[:n][loud] - lb[:n][loud]))
    return _img(_png(fig), "headset levels"), bleed


def _snapshots(take) -> str | None:
    """Front (X-Y) and side (Z-Y) views of every performer at a few frames."""
    from rig.export.bvh import world_pose

    performers = {a: m for a, m in take.performers.items() if len(m)}
    if not performers:
        return None
    fig = _figure(10, 3.6)
    axes = fig.subplots(1, 2 * SNAPSHOTS)
    colours = ("tab:blue", "tab:red", "tab:green", "tab:purple")
    for k in range(SNAPSHOTS):
        front, side = axes[2 * k], axes[2 * k + 1]
        for colour, (asset, motion) in zip(colours, performers.items()):
            row = int(round((len(motion) - 1) * (k + 0.5) / SNAPSHOTS))
            _, wp, ok = world_pose(motion, rows=np.array([row]))
            p, parents = wp[0], np.asarray(motion.parents)
            for b in range(len(parents)):
                if parents[b] >= 0 and ok[0, b] and ok[0, parents[b]]:
                    for ax, (i, j) in ((front, (0, 1)), (side, (2, 1))):
                        ax.plot([p[b, i], p[parents[b], i]], [p[b, j], p[parents[b], j]], color=colour, lw=1)
        front.set_title(f"front, {(k + 0.5) / SNAPSHOTS:.0%} into the take", fontsize=8)
        side.set_title("side", fontsize=8)
        for ax in (front, side):
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xticks([])
            ax.set_yticks([])
    return _img(_png(fig), "skeleton snapshots")


def _num(value: Any) -> str:
    return f"{value:.1f}" if isinstance(value, (int, float)) and not isinstance(value, bool) else "-"


def _calibration_rows(take, profiles: dict[str, dict]) -> str:
    rows = []
    for who in take.cast:
        p = profiles.get(who)
        if not p:
            rows.append(f"<tr><td>{_esc(who)}</td><td colspan=3>no calibration profile</td></tr>")
            continue
        bones = len(((p.get("skeleton") or {}).get("bones")) or {})
        audio = p.get("audio") or {}
        latency = p.get("latency") or {}
        heard = (
            f"speech {_num(audio.get('speech_dbfs'))} dBFS, peak {_num(audio.get('peak_dbfs'))}, "
            f"noise {_num(audio.get('noise_floor_dbfs'))}, bleed {_num(audio.get('bleed_db'))} dB"
            if audio
            else "no audio step"
        )
        claps = (
            f"{_esc(latency.get('claps'))} claps, audio after mocap {_num(latency.get('mean_offset_ms'))} ms "
            f"(spread {_num(latency.get('spread_ms'))} ms)"
            if latency
            else "no clap step"
        )
        rows.append(
            f"<tr><td>{_esc(who)}</td><td>profile v{_esc(p.get('version'))}, {_esc(p.get('created_utc'))}</td>"
            f"<td>skeleton: {bones} bones</td><td>{heard}</td><td>{claps}</td></tr>"
        )
    return "<table>" + "".join(rows) + "</table>" if rows else "<p>no cast</p>"


# ---------------------------------------------------------------------------- pages


def _take_summary(take) -> dict[str, Any]:
    sync, m = take.sync, take.manifest
    mapped = int(np.isfinite(sync.audio_sample).sum()) if sync is not None else 0
    return {
        "take": str(m.get("take") or take.path.name),
        "session": str(m.get("session") or ""),
        "state": m.get("state"),
        "verdict": getattr(sync, "verdict", None),
        "method": getattr(sync, "method", None),
        "bound_s": getattr(sync, "bound_s", None),
        "frames": len(sync.frame_number) if sync is not None else 0,
        "mapped": mapped,
        "warnings": list(take.warnings) + list(getattr(sync, "warnings", []) or []),
        "step": m.get("protocol_step") or "",
    }


def write_take_report(
    take_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, profiles: dict | None = None
) -> Path:
    """Write ``out_dir/<take>.html`` for the take at ``take_dir`` (a ready or recovered take); returns its path."""
    from rig.export.timeline import HostClock
    from rig.take.aligned import open_aligned

    take = open_aligned(take_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = _take_summary(take)
    clock = HostClock.of(take)
    parts = [f"<h1>{_esc(s['session'])} / {_esc(s['take'])}</h1>", f"<p>{_esc(s['step'])}</p>"]
    verdict = s["verdict"] or "none"
    bound = f"{s['bound_s'] * 1e6:.3g} µs" if s["bound_s"] else "-"
    parts.append(
        f"<table><tr><th>state</th><td>{_esc(s['state'])}</td></tr>"
        f"<tr><th>sync</th><td class='{_esc(verdict)}'>{_esc(verdict)} by {_esc(s['method'])}, "
        f"every mapped frame within {bound}</td></tr>"
        f"<tr><th>frames</th><td>{s['mapped']} of {s['frames']} mapped</td></tr></table>"
    )
    if s["warnings"]:
        parts.append(
            "<h2>Warnings</h2><ul class='warn'>" + "".join(f"<li>{_esc(w)}</li>" for w in s["warnings"]) + "</ul>"
        )
    if take.sync is not None:
        parts.append("<h2>Sync</h2>")
        parts += [p for p in (_residuals_plot(take), _pulse_plot(take, clock)) if p]
        parts += ["<h2>Timeline</h2>", _timeline_plot(take, clock)]
    levels, bleed = _levels(take)
    if levels:
        parts += ["<h2>Audio</h2>", levels]
        parts.append(
            "<p>bleed (the other headset's loudest tenth, heard here): "
            + ", ".join(f"{_esc(w)} {b:+.1f} dB" for w, b in bleed.items())
            + "</p>"
        )
    snaps = _snapshots(take)
    if snaps:
        parts += ["<h2>Skeletons</h2>", snaps]
    parts += ["<h2>Calibration</h2>", _calibration_rows(take, profiles if profiles is not None else _profiles(take))]
    page = out / f"{s['take']}.html"
    _write_page(page, f"{s['session']}/{s['take']}", "\n".join(parts))
    (out / f"{s['take']}.json").write_text(json.dumps({**s, "bleed_db": bleed}, indent=2, default=str) + "\n")
    log.info("report of %s: %s", take.path, page)
    return page


def _profiles(take) -> dict[str, dict]:
    """The newest calibration profile of every participant of the take, from its storage root."""
    from calibration.profile import ProfileError, ProfileStore

    store, out = ProfileStore(take.path.parent.parent), {}
    for who in take.cast:
        try:
            out[who] = store.load(who).to_json()
        except (ProfileError, OSError, ValueError, LookupError):
            continue
    return out


def _write_page(path: Path, title: str, body: str) -> None:
    text = (
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{_esc(title)}</title><style>{_STYLE}</style></head>\n<body>\n{body}\n{_CHECK}</body></html>\n"
    )
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_session_report(session_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> Path:
    """Every ready take's page and ``out_dir/index.html`` listing them; returns the index's path."""
    from rig.take.aligned import TakeNotReadyError

    from rig.store.layout import take_dirs

    session_dir, out = Path(session_dir), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for take_dir in take_dirs(session_dir):
        try:
            page = write_take_report(take_dir, out)
        except (TakeNotReadyError, OSError, ValueError, KeyError) as exc:
            rows.append(f"<tr><td>{_esc(take_dir.name)}</td><td colspan=4>no report: {_esc(exc)}</td></tr>")
            continue
        s = json.loads(page.with_suffix(".json").read_text())
        verdict = s.get("verdict") or "none"
        rows.append(
            f"<tr><td><a href='{_esc(page.name)}'>{_esc(s['take'])}</a></td><td>{_esc(s.get('state'))}</td>"
            f"<td class='{_esc(verdict)}'>{_esc(verdict)}</td><td>{s['mapped']} of {s['frames']}</td>"
            f"<td>{len(s['warnings'])} warning(s)</td></tr>"
        )
    body = (
        f"<h1>Session {_esc(session_dir.name)}</h1><table><tr><th>take</th><th>state</th><th>sync</th>"
        "<th>frames mapped</th><th>warnings</th></tr>" + "".join(rows) + "</table>"
    )
    index = out / "index.html"
    _write_page(index, f"session {session_dir.name}", body)
    return index
