"""The report page: one HTML file that holds everything it shows.

The tables are written here, as HTML, so that they read without the script; the per-frame series
(profiles.py) travel as one JSON block that ``assets/report.js`` draws (SVG plots, the 3D view on
a canvas); the camera frames are JPEG data: URIs. Nothing is fetched when the page is viewed:
no library, no font, no network (an empty data: icon, so that a browser asks for no favicon).
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict
from importlib import resources

from handgraph.estimators.kinematics import Kinematics, KinematicsConfig, MetricRow, kinematics
from handgraph.estimators.skeleton import BONES
from handgraph.estimators.types import Poses, hand_names

from .definitions import DEFINITIONS
from .frames import CameraFrame
from .profiles import Profiles, profiles

# Which table a metric's point goes in: the wrist first, open; the rest folded away.
FINGERTIP_POINTS = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip")


def _asset(name: str) -> str:
    return resources.files("handgraph.clients.report").joinpath("assets", name).read_text(encoding="utf-8")


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def format_value(value: float, unit: str) -> str:
    """A metric for reading: 3 significant digits, counts whole, a dash for no value."""
    if value is None or not math.isfinite(value):
        return "–"
    if unit == "count":
        return f"{value:.0f}"
    return f"{value:.3g}"


def _seconds(time: float) -> str:
    """A window bound for reading: to the tenth of a second."""
    return f"{round(time, 1):g}"


def _interval(row: MetricRow) -> str:
    if not (math.isfinite(row.ci_low) and math.isfinite(row.ci_high)):
        return "–"
    return f"{format_value(row.ci_low, row.unit)} to {format_value(row.ci_high, row.unit)}"


def _metric_label(metric: str) -> str:
    words = metric.replace("ldlj", "LDLJ").replace("sparc", "SPARC").replace("rms", "RMS").replace("_", " ")
    return words[0].upper() + words[1:]


def _subject_name(person, hand: str) -> str:
    if hand == "both":
        return "both hands" if person is None else f"person {person}, both hands"
    return hand if person is None else f"person {person} {hand}"


def _table(rows: list[MetricRow], caption: str, confidence: float) -> str:
    body = "".join(
        f'<tr data-person="{"" if r.person is None else r.person}" data-hand="{_e(r.hand)}" data-metric="{_e(r.metric)}" data-point="{_e(r.point)}"><th scope="row">{_e(_metric_label(r.metric))}'
        f' <code>{_e(r.metric)}</code></th><td>{_e(r.point)}</td><td class="num">{_e(format_value(r.value, r.unit))}</td>'
        f'<td class="num">{_e(_interval(r))}</td><td>{_e(r.unit)}</td><td class="definition">{_e(DEFINITIONS[r.metric])}</td></tr>'
        for r in rows
    )
    level = f"{confidence:.0%} CI"
    return (
        f'<table class="metrics"><caption>{_e(caption)}</caption><thead><tr><th>metric</th><th>point</th>'
        f'<th class="num">value</th><th class="num">{level}</th><th>unit</th><th>definition</th></tr></thead><tbody>{body}</tbody></table>'
    )


def _subject_tables(rows: list[MetricRow], name: str, confidence: float) -> str:
    """The whole recording's metrics of one hand (or a person's both hands): the wrist's table
    open, the fingertips' and the hand shape's folded."""
    if rows and rows[0].hand == "both":
        return _table(rows, f"{name}: bimanual", confidence)
    wrist = [r for r in rows if r.point == "wrist"]
    tips = [r for r in rows if r.point in FINGERTIP_POINTS]
    shape = [r for r in rows if r.point not in FINGERTIP_POINTS and r.point != "wrist"]
    parts = [_table(wrist, f"{name} hand: wrist", confidence)] if wrist else []
    for title, group in (("fingertips", tips), ("hand shape: grip and joint flexion", shape)):
        if group:
            parts.append(f"<details><summary>{_e(name)} hand: {title} ({len(group)} metrics)</summary>{_table(group, f'{name} hand: {title}', confidence)}</details>")
    return "".join(parts)


def _windows_table(rows: list[MetricRow], spans: list[tuple[float, float]]) -> str:
    """Every metric over each window: one row per hand, point and metric, one column per window."""
    cells: dict[tuple, dict] = {}
    for r in rows:
        cells.setdefault((r.person, r.hand, r.point, r.metric, r.unit), {})[r.window_start_s, r.window_end_s] = r
    head = "".join(f'<th class="num">{_seconds(a)}–{_seconds(b)} s</th>' for a, b in spans)
    body = []
    for (person, hand, point, metric, unit), by_window in cells.items():
        values = "".join(
            f'<td class="num" title="{_e(_interval(by_window[span]))}">{_e(format_value(by_window[span].value, unit))}</td>'
            if span in by_window else "<td></td>"
            for span in spans
        )  # fmt: skip
        body.append(f"<tr><td>{_e(_subject_name(person, hand))}</td><td>{_e(point)}</td><td>{_e(metric)}</td><td>{_e(unit)}</td>{values}</tr>")
    return (
        f'<table class="metrics windows"><thead><tr><th>hand</th><th>point</th><th>metric</th><th>unit</th>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _metrics_section(result: Kinematics, config: KinematicsConfig) -> str:
    start = min(r.window_start_s for r in result.rows)
    end = max(r.window_end_s for r in result.rows)
    whole_by_key: dict[tuple, MetricRow] = {}
    for r in result.rows:  # a recording no longer than one window has that window too, with the same bounds: once is enough
        if (r.window_start_s, r.window_end_s) == (start, end):
            whole_by_key.setdefault((r.person, r.hand, r.point, r.metric), r)
    whole = list(whole_by_key.values())
    subjects = list(dict.fromkeys((r.person, r.hand) for r in whole))
    tables = "".join(_subject_tables([r for r in whole if (r.person, r.hand) == s], _subject_name(*s), config.confidence) for s in subjects)
    spans = sorted({(r.window_start_s, r.window_end_s) for r in result.rows} - {(start, end)})
    if spans:
        windows = (
            f'<details class="windows"><summary>Over windows of {config.window_s:g} s ({len(spans)} windows; '
            f"hover a value for its interval)</summary>{_windows_table([r for r in result.rows if (r.window_start_s, r.window_end_s) != (start, end)], spans)}</details>"
        )
    else:
        windows = f"<p>The recording is not longer than one {config.window_s:g} s window: no windowed figures.</p>"
    return (
        f'<section id="metrics"><h2>Metrics of the whole recording ({_seconds(start)}–{_seconds(end)} s)</h2>'
        f'<p class="hint">Each value with its {config.confidence:.0%} confidence interval: {_e(result.uncertainty)}. '
        "The intervals remove the bias that measurement noise adds (basic bootstrap), so on a noisy estimate they can sit "
        "beside the value: smooth first (batch or incremental). "
        f"Units are SI (m, s, m/s, m/s^2, m/s^3, m^3, rad); 1 means dimensionless.</p>{tables}{windows}</section>"
    )


def _page_data(series: Profiles, config: KinematicsConfig) -> str:
    """The JSON the script draws from, safe inside a <script> element."""
    data = {
        "fps": series.fps,
        "times": series.times,
        "frames": series.frames,
        "bones": BONES.tolist(),
        "idleSpeed": config.idle_speed,
        "movementOnSpeed": config.movement_on_speed,
        "hands": [
            {k: v for k, v in asdict(hand).items() if k != "slot"} | {"side": hand.slot.side, "person": hand.slot.person}
            for hand in series.hands
        ],
    }
    return json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def _cameras_section(cameras: Sequence[CameraFrame]) -> str:
    if not cameras:
        return ""
    figures = "".join(
        f'<figure class="camera"><img alt="{_e(c.camera)} at frame {c.frame}" src="{c.src}"><figcaption>{_e(c.camera)}, frame {c.frame}</figcaption></figure>'
        for c in cameras
    )
    return (
        f'<section id="cameras"><h2>The cameras at frame {cameras[0].frame}</h2><p class="hint">The estimated hands '
        f"reprojected into each camera (white), at the frame where the most joints were estimated; each view cut to the region of the hands.</p>"
        f'<div class="camera-grid">{figures}</div></section>'
    )


def build_report(
    poses: Poses,
    config: KinematicsConfig = KinematicsConfig(),
    title: str = "poses",
    cameras: Sequence[CameraFrame] = (),
    progress: Callable[[int], None] | None = None,
) -> str:
    """The whole page for ``poses`` as one HTML string. title: what the recording is called
    (the poses file's name); cameras: frames from :func:`.frames.camera_frames`, or none.
    progress(n) is called after each noise draw of the confidence intervals. KinematicsError
    for poses the metrics refuse (too few frames, no hands, times off one frame rate)."""
    result = kinematics(poses, config, progress)
    series = profiles(poses, config)
    duration = series.times[-1] - series.times[0] + 1.0 / series.fps
    hands = ", ".join(hand_names(poses.hands))
    notes = "".join(f"<li>{_e(note)}</li>" for note in result.notes)
    profile_blocks = "".join(
        f'<div class="profile" data-hand="{h}"><h3><span class="swatch" style="background:{hand.colour}"></span>{_e(hand.name)}</h3>'
        f'<div class="plot" data-kind="speed" data-hand="{h}"></div><div class="plot" data-kind="aperture" data-hand="{h}"></div></div>'
        for h, hand in enumerate(series.hands)
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>Hand motion report: {_e(title)}</title><link rel="icon" href="data:,">
<style>{_asset("report.css")}</style></head>
<body>
<header><h1>Hand motion report</h1>
<p class="summary"><b>{_e(title)}</b>: {len(poses)} frames, {duration:.1f} s at {series.fps:.3g} fps; hands: {_e(hands)}.</p>
{f'<ul class="notes">{notes}</ul>' if notes else ""}</header>
<main>
{_metrics_section(result, config)}
<section id="profiles"><h2>Speed and grip over time</h2>
<p class="hint">Wrist speed and grip aperture (thumb tip to index tip) of each hand. Shaded: each movement counted in the
metrics (tinted, numbered) and idle periods (grey, speed under {config.idle_speed:g} m/s). The dashed lines are the idle
and movement-start speeds. The red line follows the 3D view's time.</p>
{profile_blocks}</section>
<section id="trajectory"><h2>3D view</h2>
<p class="hint">Drag to rotate, scroll to zoom; the slider or Play moves through time. Each hand's skeleton at that
moment, over its whole wrist path (thin line).</p>
<canvas id="view3d" width="1000" height="560"></canvas>
<div class="controls"><button id="play" type="button">Play</button><input id="scrub" type="range" min="0" max="{len(series.times) - 1}" value="0" step="1" aria-label="time">
<span id="time-label"></span></div></section>
{_cameras_section(cameras)}
</main>
<script type="application/json" id="report-data">{_page_data(series, config)}</script>
<script>{_asset("report.js")}</script>
</body></html>
"""
