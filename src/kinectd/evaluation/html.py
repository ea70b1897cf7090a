"""``kinectd evaluate --html``: the evaluation report as one self-contained HTML page.

Pure: the report dict (:func:`kinectd.evaluation.report.build_report` plus the keys
``kinectd.offline.evaluate.evaluate`` adds) and the plots as PNG bytes in, one HTML string
out. The page loads nothing: the CSS is inline and every plot is a ``data:image/png`` URI,
so the file can be mailed or archived alone. Every string from the report is escaped.

Sections: summary, the methods table (the columns of ``format_table``, the best value of
each column highlighted), per-joint MPJPE and per-bone deviation tables, the plots, and what
the metrics mean. A recording without ground truth (an imported take) gets the
ground-truth-free metrics only, and the page says so instead of showing empty columns.

A small inline script marks, once the page has loaded, how many images decoded
(``data-images-decoded`` of ``data-images`` on ``<body>``, with ``data-page-height``) and each
``<img>``'s ``data-natural-width`` and ``data-rect`` (x, y, width, height in CSS pixels): the
test reads them back from a headless browser. The page works without it.
"""

from __future__ import annotations

import base64
import html
import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

SENSOR_PREFIX = "sensor:"
BEST_SINGLE = "best_single"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class PlotImage:
    """One plot: its name (``bone_lengths``, ``joint_errors``, ``sources`` or another) and
    its PNG file's bytes."""

    name: str
    png: bytes


@dataclass(frozen=True)
class Column:
    """A metric column: the method dict's key, the header, display scale and decimals."""

    key: str
    label: str
    scale: float
    digits: int
    needs_truth: bool


METHOD_COLUMNS: tuple[Column, ...] = (
    Column("mpjpe_m", "MPJPE (cm)", 100.0, 2, True),
    Column("mpjpe_p95_m", "p95 (cm)", 100.0, 2, True),
    Column("lr_swap_rate", "swaps (%)", 100.0, 1, True),
    Column("bone_length_abs_dev_mean_m", "bone dev (mm)", 1000.0, 1, False),
    Column("jitter_m_s2", "jitter (m/s\u00b2)", 1.0, 1, False),
    Column("bbox_error", "bbox (%)", 100.0, 2, False),
)
"""The methods table, as ``kinectd.offline.evaluate.format_table`` prints it. Lower is
better in every column (jitter includes the truth's own motion, so it has a floor)."""

PLOT_CAPTIONS: dict[str, str] = {
    "bone_lengths": "Bone length over time, one panel per bone: the fused skeleton "
    "(unified, thick), the baselines (dashed), each sensor alone (thin, pale) and the "
    "fusion's ideal length (black dotted). The paper's Figs. 7-8.",
    "joint_errors": "Mean position error of each joint against ground truth, per fusion "
    "method, in centimetres.",
    "sources": "Which sensor each joint of the unified skeleton came from over time: the "
    "colour of the sensor with the largest blend weight, paler where the blend is more even "
    "(grey: none, the joint was held or missing).",
}

_CSS = """
body { font-family: "DejaVu Sans", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1150px; padding: 0 1em; color: #1a1a1a; background: #ffffff; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; margin-top: 1.8em; border-bottom: 1px solid #cccccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { padding: 0.25em 0.7em; border-bottom: 1px solid #e2e2e2; }
th, td { white-space: nowrap; }
div.wide { overflow-x: auto; }
div.wide table { font-size: 0.8em; }
div.wide th, div.wide td { padding: 0.2em 0.45em; }
th { background: #f0f0f0; text-align: left; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
td.best { background: #c8ecc8; font-weight: bold; }
tr.sensor td { color: #555555; }
table.summary th { background: none; font-weight: normal; color: #555555; }
.note { background: #fff6d6; border-left: 4px solid #e0b000; padding: 0.5em 0.9em; }
figure { margin: 1em 0 2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #e2e2e2; }
figcaption { font-size: 0.9em; color: #444444; margin-top: 0.3em; }
dt { font-weight: bold; margin-top: 0.5em; }
dd { margin-left: 1.5em; }
"""

# Runs after every image has loaded (the load event waits for them): records what decoded.
_SCRIPT = """
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var decoded = 0;
  images.forEach(function (img) {
    var r = img.getBoundingClientRect();
    img.setAttribute("data-natural-width", String(img.naturalWidth));
    img.setAttribute("data-rect", [r.left + window.scrollX, r.top + window.scrollY,
                                   r.width, r.height].map(Math.round).join(","));
    if (img.complete && img.naturalWidth > 0) { decoded += 1; }
  });
  var page = document.documentElement;
  document.body.setAttribute("data-images", String(images.length));
  document.body.setAttribute("data-images-decoded", String(decoded));
  document.body.setAttribute("data-page-height", String(page.scrollHeight));
});
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _number(value: object) -> float | None:
    """A finite float from the report, else None (missing, null, NaN)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _format(value: float | None, scale: float, digits: int) -> str:
    return "\u2013" if value is None else f"{value * scale:.{digits}f}"


def png_size(png: bytes) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk; ValueError if not a PNG."""
    if len(png) < 24 or not png.startswith(_PNG_SIGNATURE) or png[12:16] != b"IHDR":
        raise ValueError("expected PNG bytes (signature and IHDR chunk)")
    width, height = struct.unpack(">II", png[16:24])
    return int(width), int(height)


def has_ground_truth(report: Mapping[str, Any]) -> bool:
    """Whether any method was judged against ground truth (``mpjpe_m`` present)."""
    return any("mpjpe_m" in m for m in report.get("methods", {}).values())


def _method_label(name: str, metrics: Mapping[str, Any]) -> str:
    return f"{name} ({metrics['sensor']})" if "sensor" in metrics else name


def _best_flags(values: Sequence[float | None]) -> list[bool]:
    """True where a value equals the smallest finite one (ties all win)."""
    finite = [v for v in values if v is not None]
    best = min(finite) if finite else None
    return [v is not None and v == best for v in values]


def _num_cell(value: float | None, scale: float, digits: int, best: bool) -> str:
    cls = "num best" if best else "num"
    return f'<td class="{cls}">{_format(value, scale, digits)}</td>'


def _table(header: Sequence[str], rows: Iterable[str], css_class: str = "") -> str:
    head = "".join(
        f'<th class="num">{_e(h)}</th>' if i else f"<th>{_e(h)}</th>" for i, h in enumerate(header)
    )
    cls = f' class="{css_class}"' if css_class else ""
    return f"<table{cls}><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


# --------------------------------------------------------------------------- sections


def _frame_time(frame_time_s: float | None) -> str:
    if frame_time_s is None or frame_time_s <= 0:
        return "\u2013"
    return f"{frame_time_s * 1000:.1f} ms (median step, {1.0 / frame_time_s:.1f} frame sets/s)"


def _summary(report: Mapping[str, Any]) -> str:
    frame_time = _number(report.get("frame_time_s"))
    sensors = report.get("sensors", [])
    rows = [
        ("recording", _e(report.get("recording", "?"))),
        ("frame sets", _e(report.get("frames", 0))),
        ("sensors", _e(", ".join(str(s) for s in sensors)) if sensors else "none listed"),
        ("frame time", _frame_time(frame_time)),
        ("bad messages dropped", _e(report.get("bad_messages", 0))),
        ("ground truth", "yes" if has_ground_truth(report) else "no"),
    ]
    truth_bbox = _number(report.get("truth_bbox_error"))
    if truth_bbox is not None:
        rows.append(("bbox error of the true skeleton (floor)", f"{truth_bbox * 100:.2f} %"))
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f'<h2>Summary</h2><table class="summary"><tbody>{body}</tbody></table>'


def _shown_columns(methods: Mapping[str, Mapping[str, Any]]) -> tuple[list[Column], list[Column]]:
    """(columns with at least one value, columns with none anywhere)."""

    def filled(col: Column) -> bool:
        return any(_number(m.get(col.key)) is not None for m in methods.values())

    return [c for c in METHOD_COLUMNS if filled(c)], [c for c in METHOD_COLUMNS if not filled(c)]


def _missing_note(report: Mapping[str, Any], empty: Sequence[Column]) -> str:
    notes = []
    if not has_ground_truth(report):
        notes.append(
            "This recording has no ground truth (for example an imported take): only the "
            "ground-truth-free metrics are shown (bone-length deviation, jitter and, where "
            "measured, bounding-box error). MPJPE, its 95th percentile, left/right swaps "
            "and the per-joint errors need the simulator's truth."
        )
    if any(c.key == "bbox_error" for c in empty):
        notes.append(
            "No bounding-box error was measured: it needs the depth images and the "
            "fusion's per-set measurements (not written by kinectd fuse --no-baselines, "
            "nor possible for skeleton-only imports)."
        )
    return "".join(f'<p class="note">{_e(n)}</p>' for n in notes)


def _methods(report: Mapping[str, Any]) -> str:
    methods: Mapping[str, Mapping[str, Any]] = report.get("methods", {})
    shown, empty = _shown_columns(methods)
    names = list(methods)
    best = {c.key: _best_flags([_number(methods[n].get(c.key)) for n in names]) for c in shown}
    rows = []
    for i, name in enumerate(names):
        m = methods[name]
        cells = "".join(
            _num_cell(_number(m.get(c.key)), c.scale, c.digits, best[c.key][i]) for c in shown
        )
        cls = ' class="sensor"' if name.startswith(SENSOR_PREFIX) else ""
        rows.append(f"<tr{cls}><td>{_e(_method_label(name, m))}</td>{cells}</tr>")
    table = _table(["method", *(c.label for c in shown)], rows, "methods")
    legend = (
        "Lower is better in every column; the best value of each column is highlighted "
        "(ties all are)."
    )
    if BEST_SINGLE in methods:
        legend += (
            f" <code>{BEST_SINGLE}</code> is an oracle: the one sensor with the lowest MPJPE "
            "over the take."
        )
    legend = f"<p>{legend}</p>"
    return f"<h2>Methods</h2>{_missing_note(report, empty)}{legend}{table}"


def _per_item(
    report: Mapping[str, Any],
    key: str,
    title: str,
    item: str,
    scale: float,
    unit: str,
    extra: Mapping[str, str] | None = None,
) -> str:
    """A table of ``methods[*][key]`` (a dict item -> metres): a row per item, a column per
    method, the best method of each row highlighted; "" when no method has it."""
    methods = {n: m[key] for n, m in report.get("methods", {}).items() if m.get(key)}
    if not methods:
        return ""
    items = list(next(iter(methods.values())))
    names = list(methods)
    rows = []
    for it in items:
        values = [_number(methods[n].get(it)) for n in names]
        cells = "".join(
            _num_cell(v, scale, 1, b) for v, b in zip(values, _best_flags(values), strict=True)
        )
        more = f'<td class="num">{_e(extra.get(it, ""))}</td>' if extra is not None else ""
        rows.append(f"<tr><td>{_e(it)}</td>{more}{cells}</tr>")
    header = [item, *(["ideal (cm)"] if extra is not None else []), *names]
    return f'<h2>{_e(title)} ({_e(unit)})</h2><div class="wide">{_table(header, rows, key)}</div>'


def _ideal_cm(report: Mapping[str, Any]) -> dict[str, str]:
    ideal = report.get("ideal_bone_lengths_m", {})
    return {b: _format(_number(v), 100.0, 1) for b, v in ideal.items()}


def _plots(images: Sequence[PlotImage]) -> str:
    if not images:
        return ""
    parts = []
    for image in images:
        width, height = png_size(image.png)
        data = base64.b64encode(image.png).decode("ascii")
        caption = PLOT_CAPTIONS.get(image.name, image.name)
        parts.append(
            f'<figure id="plot-{_e(image.name)}"><img src="data:image/png;base64,{data}" '
            f'width="{width}" height="{height}" alt="{_e(image.name)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>"
        )
    return "<h2>Plots</h2>" + "".join(parts)


_METRICS_TEXT: tuple[tuple[str, str], ...] = (
    (
        "MPJPE",
        "mean per-joint position error: the distance of each joint from the true "
        "one, averaged over joints and frame sets. p95 is its 95th percentile.",
    ),
    ("swaps", "the share of frame sets whose left and right limbs are exchanged."),
    (
        "bone dev",
        "the paper's Tables I/II: |mean bone length - ideal length|, averaged "
        "over the 19 bones; ideal = the fusion's own warm-up estimate. Needs no truth.",
    ),
    (
        "jitter",
        "mean acceleration magnitude of the joints; the truth's own motion is part "
        "of it, so it never reaches zero.",
    ),
    (
        "bbox",
        "the paper's Eq. 5: the fraction of the user's merged depth cloud outside "
        "every bone's box, mean over frame sets.",
    ),
)


def _metrics_help() -> str:
    items = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in _METRICS_TEXT)
    return (
        f"<h2>What the metrics mean</h2><dl>{items}</dl>"
        "<p>The method, the commands and the results per motion are described in "
        "docs/evaluation.md in the kinectd source tree.</p>"
    )


def render_html(report: Mapping[str, Any], images: Sequence[PlotImage] = ()) -> str:
    """The whole page for ``report``, with ``images`` in the given order.

    Raises:
        ValueError: an image is not PNG bytes (naming it).
    """
    for image in images:
        try:
            png_size(image.png)
        except ValueError as exc:
            raise ValueError(f"plot {image.name!r}: {exc}") from None
    recording = str(report.get("recording", "recording"))
    body = "".join(
        [
            f"<h1>kinectd evaluation: {_e(recording.rsplit('/', 1)[-1])}</h1>",
            _summary(report),
            _methods(report),
            _per_item(report, "per_joint_mpjpe_m", "Per-joint MPJPE", "joint", 100.0, "cm"),
            _per_item(
                report,
                "bone_length_abs_dev_m",
                "Per-bone |mean length - ideal|",
                "bone",
                1000.0,
                "mm",
                extra=_ideal_cm(report),
            ),
            _plots(images),
            _metrics_help(),
        ]
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>kinectd evaluation: {_e(recording)}</title>"
        f"<style>{_CSS}</style></head>\n<body>{body}\n<script>{_SCRIPT}</script></body></html>\n"
    )
