"""``daa-replay``: a decision log (JSON lines) → an HTML report and PNGs, to look at after a flight.

The report is one self-contained HTML file (inline SVG and a few lines of inline JavaScript, no
fetches: it works offline): the ownship's and every intruder's track on a local east/north map,
and a time line of the threat level, the observed course and the commanded heading, with the
fallback, hand-back and refused-command events marked. With matplotlib installed (the ``sim``
extra) the same two panels are also written as PNGs.

Exit codes: 0, or 2 with one line when the log cannot be read or holds no decision.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daa_service.geodesy import east_north_offset

LEVEL_COLOURS = {"NONE": "#9aa5b1", "LOW": "#f0a202", "HIGH": "#d1495b"}
MAP_SIZE = (640, 520)
TIMELINE_SIZE = (900, 300)
MARGIN = 40


class ReplayError(Exception):
    """A log that cannot be replayed; the message is meant for the user."""


@dataclass
class Flight:
    """What the report draws, from the log's records (SI units, metres east/north of the first fix)."""

    time_s: list[float] = field(default_factory=list)
    own_east_north: list[tuple[float, float]] = field(default_factory=list)
    course_deg: list[float] = field(default_factory=list)
    command_deg: list[float] = field(default_factory=list)
    level: list[str] = field(default_factory=list)
    decided_by: list[str] = field(default_factory=list)
    intruders: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    events: list[tuple[float, str, str]] = field(default_factory=list)  # time, kind, text


def read_log(path: Path) -> Flight:
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ReplayError(f"decision log {path} cannot be read: {error}") from None
    flight, origin = Flight(), None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise ReplayError(f"decision log {path}, line {number}: not JSON ({error.msg})") from None
        if not isinstance(record, dict):
            raise ReplayError(f"decision log {path}, line {number}: not a JSON object")
        event = record.get("event", "decision")
        time_s = record.get("vehicle_time_s")
        if event == "decision":
            try:
                own = record["ownship"]
                if origin is None:
                    origin = (own["lat_deg"], own["lon_deg"])
                east, north = map(
                    float, east_north_offset(origin[0], origin[1], own["lat_deg"], own["lon_deg"])
                )
                flight.time_s.append(float(time_s))
                flight.own_east_north.append((east, north))
                flight.course_deg.append(float(own["course_deg"]))
                flight.command_deg.append(float(record["setpoint"]["heading_deg"]))
                levels = [track["level"] for track in record.get("tracks", [])]
                flight.level.append(max(levels, key=list(LEVEL_COLOURS).index, default="NONE"))
                flight.decided_by.append(record.get("decided_by", ""))
                for track in record.get("tracks", []):
                    name = f"{track['source']}:{track['id']:06X}"
                    point = (float(time_s), east + track["east_m"], north + track["north_m"])
                    flight.intruders.setdefault(name, []).append(point)
            except (KeyError, TypeError, ValueError) as error:
                raise ReplayError(
                    f"decision log {path}, line {number}: not a decision record ({error})"
                ) from None
            if record.get("fallback_reason"):
                flight.events.append((float(time_s), "fallback", record["fallback_reason"]))
        elif time_s is not None:
            text = _event_text(event, record)
            if text is not None:
                flight.events.append((float(time_s), event, text))
    if not flight.time_s:
        raise ReplayError(f"decision log {path} holds no decision record")
    # the same fallback reason at every decision: keep only its first occurrence in a run
    flight.events = [e for i, e in enumerate(flight.events) if i == 0 or e[1:] != flight.events[i - 1][1:]]
    return flight


def _event_text(event: str, record: dict[str, Any]) -> str | None:
    if event == "handback":
        return f"hand-back: {record.get('detail', '')}"
    if event == "command_ack" and record.get("result") not in ("ACCEPTED", "IN_PROGRESS"):
        return f"command {record.get('command')} {record.get('result')}"
    if event == "autopilot_statustext":
        return f"autopilot: {record.get('text', '')}"
    return None


class _Scale:
    """Data → pixel coordinates of a panel, equal axes when ``equal``."""

    def __init__(self, xs, ys, size, equal=False):
        self.x0, self.x1 = min(xs), max(xs)
        self.y0, self.y1 = min(ys), max(ys)
        if self.x1 - self.x0 < 1e-9:
            self.x0, self.x1 = self.x0 - 1, self.x1 + 1
        if self.y1 - self.y0 < 1e-9:
            self.y0, self.y1 = self.y0 - 1, self.y1 + 1
        width, height = size[0] - 2 * MARGIN, size[1] - 2 * MARGIN
        self.sx, self.sy = width / (self.x1 - self.x0), height / (self.y1 - self.y0)
        if equal:
            self.sx = self.sy = min(self.sx, self.sy)
        self.height = size[1]

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        return MARGIN + (x - self.x0) * self.sx, self.height - MARGIN - (y - self.y0) * self.sy


def _polyline(points, colour, width=2.0, dash="") -> str:
    coords = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
    dashed = f' stroke-dasharray="{dash}"' if dash else ""
    return f'<polyline fill="none" stroke="{colour}" stroke-width="{width}"{dashed} points="{coords}"/>'


def map_svg(flight: Flight) -> str:
    xs = [p[0] for p in flight.own_east_north] + [p[1] for t in flight.intruders.values() for p in t]
    ys = [p[1] for p in flight.own_east_north] + [p[2] for t in flight.intruders.values() for p in t]
    scale = _Scale(xs, ys, MAP_SIZE, equal=True)
    parts = [_polyline([scale(*p) for p in flight.own_east_north], "#1f6feb", 3.0)]
    start = scale(*flight.own_east_north[0])
    parts.append(
        f'<circle cx="{start[0]:.1f}" cy="{start[1]:.1f}" r="5" fill="#1f6feb">'
        "<title>ownship start</title></circle>"
    )
    for name, points in flight.intruders.items():
        pixels = [scale(p[1], p[2]) for p in points]
        parts.append(_polyline(pixels, "#d1495b", 2.0, "6 4"))
        parts.append(
            f'<circle class="intruder" cx="{pixels[0][0]:.1f}" cy="{pixels[0][1]:.1f}" r="4" fill="#d1495b">'
            f"<title>{html.escape(name)}</title></circle>"
        )
    extent = max(scale.x1 - scale.x0, scale.y1 - scale.y0)
    bar = 10 ** math.floor(math.log10(max(extent / 4, 1e-3)))
    x, y = MARGIN, MAP_SIZE[1] - MARGIN / 2
    parts.append(
        f'<line x1="{x}" y1="{y}" x2="{x + bar * scale.sx:.1f}" y2="{y}" stroke="black" stroke-width="2"/>'
    )
    parts.append(f'<text x="{x}" y="{y - 5}" font-size="12">{bar:g} m</text>')
    parts.append(
        f'<text x="{MARGIN}" y="20" font-size="14">Tracks (east/north of the first fix; N up)</text>'
    )
    return _svg("map", MAP_SIZE, parts)


def timeline_svg(flight: Flight) -> str:
    times = flight.time_s
    scale = _Scale(times, [0.0, 360.0], TIMELINE_SIZE)
    parts = []
    for i in range(len(times) - 1):  # the threat level as a band along the bottom
        x0, _ = scale(times[i], 0)
        x1, _ = scale(times[i + 1], 0)
        parts.append(
            f'<rect class="level" x="{x0:.1f}" y="{TIMELINE_SIZE[1] - MARGIN:.1f}" '
            f'width="{max(x1 - x0, 1):.1f}" '
            f'height="8" fill="{LEVEL_COLOURS[flight.level[i]]}"><title>{flight.level[i]}</title></rect>'
        )
    parts.append(_polyline([scale(t, c) for t, c in zip(times, flight.course_deg, strict=True)], "#1f6feb"))
    parts.append(
        _polyline([scale(t, c) for t, c in zip(times, flight.command_deg, strict=True)], "#2a9d8f", 2, "5 3")
    )
    for time_s, kind, text in flight.events:
        x, _ = scale(time_s, 0)
        colour = "#d1495b" if kind in ("fallback", "command_ack") else "#6c757d"
        parts.append(
            f'<line class="event" x1="{x:.1f}" y1="{MARGIN}" x2="{x:.1f}" y2="{TIMELINE_SIZE[1] - MARGIN}" '
            f'stroke="{colour}" stroke-width="1.5">'
            f"<title>{html.escape(f'{time_s:.1f} s {text}')}</title></line>"
        )
    for degrees in (0, 90, 180, 270, 360):
        _, y = scale(times[0], degrees)
        parts.append(f'<text x="4" y="{y + 4:.1f}" font-size="11">{degrees}°</text>')
    parts.append(
        f'<text x="{MARGIN}" y="20" font-size="14">Course (blue), command (green, dashed), threat level '
        f"(band), events (lines) over vehicle time {times[0]:.0f}–{times[-1]:.0f} s</text>"
    )
    return _svg("timeline", TIMELINE_SIZE, parts)


def _svg(ident: str, size: tuple[int, int], parts: list[str]) -> str:
    body = "\n".join(parts)
    return (
        f'<svg id="{ident}" xmlns="http://www.w3.org/2000/svg" width="{size[0]}" height="{size[1]}" '
        f'viewBox="0 0 {size[0]} {size[1]}" style="background:#fff;border:1px solid #ccc">\n{body}\n</svg>'
    )


SCRIPT = """
window.onerror = function (message) { document.getElementById('status').textContent = 'error: ' + message; };
document.addEventListener('DOMContentLoaded', function () {
  var info = document.getElementById('hover');
  document.querySelectorAll('svg title').forEach(function (title) {
    title.parentNode.addEventListener('mouseover', function () { info.textContent = title.textContent; });
  });
  var drawn = document.querySelectorAll('#map polyline').length > 0 &&
              document.querySelectorAll('#timeline polyline').length > 0;
  document.getElementById('status').textContent = drawn ? 'drawn' : 'error: nothing drawn';
});
"""


def report_html(flight: Flight, source: str) -> str:
    decided = [d for d in flight.decided_by if d]
    fallback = sum(d == "resolver" for d in decided)
    rows = "".join(
        f"<tr><td>{t:.1f}</td><td>{html.escape(kind)}</td><td>{html.escape(text)}</td></tr>"
        for t, kind, text in flight.events
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>daa-replay: {html.escape(source)}</title>
<style>body{{font-family:sans-serif;margin:1em}} td,th{{padding:2px 8px;text-align:left}}</style>
<script>{SCRIPT}</script></head>
<body>
<h1>Decision log {html.escape(source)}</h1>
<p>{len(flight.time_s)} decision records, vehicle time {flight.time_s[0]:.1f}–{flight.time_s[-1]:.1f} s;
{len(flight.intruders)} intruders; {len(decided)} decisions while a threat was HIGH, {fallback} of them by the
fallback resolver. Status: <span id="status">loading</span>. <span id="hover"></span></p>
{map_svg(flight)}
{timeline_svg(flight)}
<h2>Events</h2>
<table><tr><th>vehicle time (s)</th><th>kind</th><th>what</th></tr>{rows}</table>
</body></html>
"""


def write_pngs(flight: Flight, out: Path) -> list[Path]:
    """The map and the time line as PNGs (matplotlib, from the ``sim`` extra); [] without it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    figure, axes = plt.subplots(figsize=(6, 5))
    axes.plot(*zip(*flight.own_east_north, strict=True), color="#1f6feb", label="ownship")
    for name, points in flight.intruders.items():
        axes.plot([p[1] for p in points], [p[2] for p in points], "--", color="#d1495b", label=name)
    axes.set_aspect("equal")
    axes.set_xlabel("east (m)")
    axes.set_ylabel("north (m)")
    axes.legend(fontsize=7)
    figure.savefig(out / "map.png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    figure, axes = plt.subplots(figsize=(9, 3))
    axes.plot(flight.time_s, flight.course_deg, color="#1f6feb", label="course")
    axes.plot(flight.time_s, flight.command_deg, "--", color="#2a9d8f", label="command")
    for time_s, _kind, _text in flight.events:
        axes.axvline(time_s, color="#d1495b", linewidth=0.8)
    axes.set_xlabel("vehicle time (s)")
    axes.set_ylabel("degrees")
    axes.legend(fontsize=7)
    figure.savefig(out / "timeline.png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    return [out / "map.png", out / "timeline.png"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="daa-replay", description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="decision log (JSON lines) of daa-service --decision-log")
    parser.add_argument("--out", type=Path, default=Path("replay"), help="output directory (default: replay)")
    args = parser.parse_args(argv)
    try:
        flight = read_log(args.log)
    except ReplayError as error:
        print(f"daa-replay: {error}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    report = args.out / "report.html"
    report.write_text(report_html(flight, args.log.name))
    written = [report, *write_pngs(flight, args.out)]
    print("\n".join(str(path) for path in written))
    return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    run()
