"""The charts of ``nmbake bench``: speed against accuracy, log-log, one figure per task.

A chart is a list of :class:`Series` and notes. Peers (other tools, measured in the same run)
get their own marker and "(peer)" in the legend; a peer that could not run is named in a note
under the chart. Point labels are placed where they overlap no other text, marker or the
axes' edge, so every chart stays readable whatever the numbers (tests/test_bench.py checks
that no text overlaps another or leaves the figure).
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path
from typing import Any

from nmbake.errors import StepError

PEER_MARKER = "*"
FIG_SIZE = (9.0, 5.2)
DPI = 110


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend; a StepError (exit 3) when it cannot load."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise StepError(f"bench: cannot draw charts: {exc}; install matplotlib "
                        "(pip install matplotlib, a dependency of nmbake)") from None
    return plt


@dataclasses.dataclass
class Series:
    """One legend entry: points (x, y), an optional label per point, joined by a line or not."""

    label: str
    xs: list[float]
    ys: list[float]
    marker: str | None = None  # default: "o", or PEER_MARKER for a peer
    point_labels: list[str] | None = None
    line: bool = False
    peer: bool = False
    color: str | None = None


def link(xs: list[float], ys: list[float]) -> Series:
    """A thin grey line between points of other series, with no legend entry."""
    return Series("_link", xs, ys, marker="none", line=True)


def _log_limits(values: list[float], min_ratio: float = 4.0) -> tuple[float, float]:
    """Log-axis limits around ``values`` spanning at least ``min_ratio``, with a margin, so
    some "nice" ticks always fall inside."""
    lo, hi = min(values), max(values)
    mid = math.sqrt(lo * hi)
    span = max(hi / lo, min_ratio) * 1.6  # 1.6: room for labels beside the end points
    return mid / math.sqrt(span), mid * math.sqrt(span)


def _style_log_axis(axis: Any, lo: float, hi: float) -> None:
    """Plain-number ticks, more per decade over narrow ranges (1, 1.5, 2, 3, 5, 7) than over
    wide ones (1, 2, 5; 1, 3; 1); minor ticks unlabelled, so labels never crowd."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    decades = math.log10(hi / lo)
    subs = ((1.0, 1.5, 2.0, 3.0, 5.0, 7.0) if decades <= 1.2 else (1.0, 2.0, 5.0)
            if decades <= 2.5 else (1.0, 3.0) if decades <= 4.5 else (1.0,))
    axis.set_major_locator(LogLocator(base=10, subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_locator(LogLocator(base=10, subs=tuple(range(2, 10))))
    axis.set_minor_formatter(NullFormatter())


def _overlap(a: Any, b: Any) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w * h if w > 0 and h > 0 else 0.0


# Where a label may go, relative to its point: (dx, dy) direction and its alignment.
_DIRECTIONS = ((1, 1, "left", "bottom"), (1, -1, "left", "top"), (-1, 1, "right", "bottom"),
               (-1, -1, "right", "top"), (0, 1, "center", "bottom"), (0, -1, "center", "top"),
               (1, 0, "left", "center"), (-1, 0, "right", "center"))


def place_labels(fig: Any, ax: Any, items: list[tuple[str, float, float]],
                 fontsize: float = 7.5) -> None:
    """Annotate each ``(text, x, y)`` at the nearest spot inside the axes that overlaps no
    other text or marker and lies clearly nearer its own point than any other (so it cannot
    be read as another point's label); beyond the first ring a leader line joins label and point."""
    from matplotlib.transforms import Bbox

    renderer = fig.canvas.get_renderer()
    inside = ax.get_window_extent(renderer).padded(-2)
    taken = [t.get_window_extent(renderer) for t in fig.findobj(_text_class())
             if t.get_visible() and t.get_text()]
    points = [tuple(ax.transData.transform((x, y))) for _, x, y in items]
    taken += [Bbox.from_extents(px - 4, py - 4, px + 4, py + 4) for px, py in points]
    for k, (text, x, y) in enumerate(items):
        best: tuple[float, Any, Any] | None = None
        for dist in (5, 9, 15, 24, 36, 52):
            for dx, dy, ha, va in _DIRECTIONS:
                ann = ax.annotate(text, (x, y), xytext=(dx * dist, dy * dist),
                                  textcoords="offset points", ha=ha, va=va, fontsize=fontsize,
                                  arrowprops={"arrowstyle": "-", "lw": 0.5, "color": "0.5"}
                                  if dist >= 9 else None)
                box = _text_box(ann, renderer)
                cost = _label_cost(box, k, points, taken, inside)
                if best is None or cost < best[0]:
                    if best is not None:
                        best[1].remove()
                    best = (cost, ann, box)
                else:
                    ann.remove()
                if cost == 0:
                    break
            if best is not None and best[0] == 0:
                break
        assert best is not None
        taken.append(best[2])


def _label_cost(box: Any, own: int, points: list[tuple[float, float]], taken: list[Any],
                inside: Any) -> float:
    """0 for a good spot; leaving the axes costs most, then any overlap (per pixel), then
    lying anywhere near as close to another point as to its own (graded, 0 when the other
    point is over twice as far)."""
    def gap(p: tuple[float, float]) -> float:
        return math.hypot(max(box.x0 - p[0], 0, p[0] - box.x1), max(box.y0 - p[1], 0,
                                                                  p[1] - box.y1))

    out = not (inside.contains(box.x0, box.y0) and inside.contains(box.x1, box.y1))
    others = [gap(p) for i, p in enumerate(points) if i != own]
    ratio = (gap(points[own]) + 1.5) / (min(others, default=math.inf) + 1e-9)
    return 1e9 * out + 1e3 * sum(_overlap(box, t) for t in taken) + (ratio if ratio > 0.5
                                                                      else 0.0)


def _text_class() -> type:
    from matplotlib.text import Text

    return Text


def _text_box(text: Any, renderer: Any) -> Any:
    """The extent of a text's glyphs alone (an annotation's own extent adds its arrow)."""
    from matplotlib.text import Text

    if hasattr(text, "update_positions"):
        text.update_positions(renderer)
    return Text.get_window_extent(text, renderer)


def figure(title: str, xlabel: str, ylabel: str, series: list[Series],
           notes: list[str] = ()) -> Any:
    """The speed/accuracy figure: series on log-log axes, legend outside on the right, notes
    wrapped under the chart, point labels placed last."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=FIG_SIZE, dpi=DPI)
    items = []
    for s in series:
        if s.label == "_link":
            ax.plot(s.xs, s.ys, color="0.7", lw=0.8, zorder=1, label="_nolegend_")
            continue
        label = textwrap.fill(s.label + (" (peer)" if s.peer and "(peer)" not in s.label
                                         else ""), 30)
        marker = s.marker or (PEER_MARKER if s.peer else "o")
        style = {"marker": marker, "markersize": 12 if marker == PEER_MARKER else 7,
                 "linestyle": "-" if s.line else "none"}
        if s.peer:
            style.update(color="black", markerfacecolor="gold")
        elif s.color:
            style["color"] = s.color
        ax.plot(s.xs, s.ys, label=label, **style)
        if s.point_labels:
            items += list(zip(s.point_labels, s.xs, s.ys, strict=True))
    xs = [x for s in series for x in s.xs]
    ys = [y for s in series for y in s.ys]
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(*_log_limits(xs))
    ax.set_ylim(*_log_limits(ys))
    _style_log_axis(ax.xaxis, *ax.get_xlim())
    _style_log_axis(ax.yaxis, *ax.get_ylim())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.12)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, fontsize=8)
    note = "\n".join(textwrap.fill(n, 120) for n in notes)
    bottom = 0.0
    if note:
        fig.text(0.01, 0.01, note, fontsize=7.5, va="bottom", ha="left")
        bottom = (0.16 * (note.count("\n") + 1) + 0.08) / FIG_SIZE[1]
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.canvas.draw()
    place_labels(fig, ax, items)
    return fig


def save(fig: Any, path: Path) -> Path:
    """Write the chart atomically (a full disk is one OutputError, no partial file)."""
    from nmbake.io.files import atomic_output

    plt = pyplot()
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def positive(v: float, floor: float = 1e-5) -> float:
    """Log axes cannot show 0: tiny values are drawn at ``floor``."""
    return max(float(v), floor)


def _absent(*peers: dict[str, Any] | None) -> list[str]:
    return [f"Not measured (absent here): {p['absent']}." for p in peers if p and p.get("absent")]


def figure_height2normal(res: dict[str, Any]) -> Any:
    """Time per megapixel against RMS error at one wavelength: the filters in memory by input
    depth, and the whole command beside nvcompress's (the peer) on the same 8-bit PNG."""
    acc = res["accuracy"]
    lam = 8 if any(r["wavelength"] == 8 for r in acc) else acc[0]["wavelength"]
    at = [r for r in acc if r["wavelength"] == lam]
    series = []
    names = list(dict.fromkeys(r["filter"] for r in at if r["filter"] != "auto"))
    for bits, marker in ((8, "o"), (16, "s")):
        pts = [next(r for r in at if r["input_bits"] == bits and r["filter"] == n)
               for n in names]
        series.append(Series(f"{bits}-bit heights, in memory", [r["ms_per_mpx"] for r in pts],
                             [positive(r["rms_deg"], 1e-4) for r in pts], marker,
                             # one label per filter, at its 8-bit point; a grey line joins
                             # that to its 16-bit point (the same time)
                             names if bits == 8 else None))
    for n in names:
        rs = [r for r in at if r["filter"] == n]
        series.append(link([r["ms_per_mpx"] for r in rs], [positive(r["rms_deg"], 1e-4)
                                                            for r in rs]))
    e2e = res["end_to_end"]
    mpx = e2e["size"] ** 2 / 1e6
    auto8 = next(r for r in at if r["filter"] == "auto" and r["input_bits"] == 8)
    series.append(Series(f"nmbake height2normal, whole command ({e2e['size']}² 8-bit PNG)",
                         [e2e["nmbake_seconds"] * 1e3 / mpx], [positive(auto8["rms_deg"], 1e-4)],
                         "P", [f"auto ({auto8['chosen']})"], color="C4"))
    peer = res.get("peers", {}).get("nvcompress")
    nv = [r for r in (peer or {}).get("rows", []) if r["wavelength"] == lam
          and r["input_bits"] == 8]
    notes = [*_absent(peer), "Filters in memory: 16-bit heights in, 8-bit normals out (time); "
             "whole commands: an 8-bit PNG in and out (time, start-up included)."]
    if nv and e2e.get("nvcompress_seconds"):
        series.append(Series("nvcompress -tonormal, whole command", [
            e2e["nvcompress_seconds"] * 1e3 / mpx], [nv[0]["rms_deg"]], point_labels=["NVTT"],
            peer=True))
        notes.append("nvcompress has a fixed strength: its heights are scaled to the same "
                     "slopes; its one-texel shift and red sign are undone; its output is 8-bit "
                     "and truncated (the filters in memory are judged at float output).")
    return figure("height2normal: speed against accuracy",
                  "time per megapixel (ms)",
                  f"RMS normal error (degrees), wavelengths >= {lam:g} texels", series, notes)


def figure_tangents(res: dict[str, Any]) -> Any:
    """Seconds per million triangles against the RMS angle to the analytic dP/du, each method
    down its refinements; gltf-transform (the peer) and nmbake as whole commands."""
    acc = res["accuracy"]
    series = []
    methods = list(dict.fromkeys(r["method"] for r in acc))
    colour = {m: f"C{i}" for i, m in enumerate(methods)}
    for m in methods:
        rs = [r for r in acc if r["method"] == m]
        series.append(Series(f"{m} (computation)", [r["seconds_per_mtri"] for r in rs],
                             [positive(r["rms_deg"]) for r in rs], line=True, color=colour[m]))
    t = {r["method"]: r["seconds_per_mtri"] for r in acc}
    for r in res.get("reference") or []:
        series.append(Series(f"{r['method']}: mean angle to the C MikkTSpace reference",
                             [t[r["method"]]], [positive(r["mean_deg"])], "x",
                             color=colour[r["method"]]))
    peer = res.get("peers", {}).get("gltf_transform")
    notes = _absent(peer)
    if peer and peer.get("rows"):
        rows = peer["rows"]
        mk = [r for r in acc if r["method"] == "mikktspace"]
        series.append(Series("nmbake tangents, whole command", [
            peer["nmbake_command_seconds_per_mtri"]] * len(mk),
            [positive(r["rms_deg"]) for r in mk], "P", line=True, color="C4"))
        series.append(Series("gltf-transform tangents, whole command",
                             [r["seconds_per_mtri"] for r in rows],
                             [positive(r["rms_deg"]) for r in rows], line=True, peer=True))
    quads = sorted({r["quads_around"] for r in acc})
    notes.append(f"Each line runs down the refinements of the torus: {', '.join(map(str, quads))}"
                 " quads around, from the top. Whole commands: a "
                 f"{(peer or {}).get('time_triangles', '?')}-triangle GLB in and out.")
    from nmbake.bench.peers import blender_note

    notes.append(blender_note("MikkTSpace tangents") + ".")
    return figure("tangents: speed against accuracy",
                  "seconds per million triangles",
                  "RMS angle to the exact dP/du (degrees)", series, notes)


def figure_bake(res: dict[str, Any]) -> Any:
    """Bake time per megatexel against the mean angle to the analytic normal."""
    from nmbake.bench.peers import blender_note

    series = []
    for proj, marker in (("averaged", "o"), ("hard", "s")):
        rs = [r for r in res["accuracy"] if r["projection"] == proj]
        series.append(Series(f"{proj} projection", [r["ms_per_mtexel"] for r in rs],
                             [positive(r["mean_deg"]) for r in rs], marker,
                             [f"{r['samples']} spp" for r in rs], line=True))
    return figure("bake: speed against accuracy", "bake time per megatexel (ms)",
                  "mean angle to the analytic normal (degrees)", series,
                  [blender_note("Cycles bake") + "."])


def figure_unwrap(res: dict[str, Any]) -> Any:
    """Time per million triangles against the mean area stretch above 1: nmbake by cluster
    size, and xatlas called directly (the peer) on the same torus."""
    rs = res["accuracy"]
    series = [Series("xatlas via nmbake, by cluster size", [r["seconds_per_mtri"] for r in rs],
                     [positive(r["area_stretch_mean"] - 1, 1e-4) for r in rs],
                     point_labels=[f"{r['chunk_triangles']} per cluster" for r in rs],
                     line=True)]
    peers = res.get("peers", {})
    notes = _absent(peers.get("xatlas"), peers.get("gltf_transform"))
    for key, what in (("xatlas", "xatlas alone, one call"),
                      ("gltf_transform", "gltf-transform unwrap, whole command")):
        for r in (peers.get(key) or {}).get("rows", []):
            series.append(Series(what, [r["seconds_per_mtri"]],
                                 [positive(r["area_stretch_mean"] - 1, 1e-4)],
                                 marker="D" if key == "gltf_transform" else None,
                                 point_labels=[f"{r['charts']} charts"], peer=True))
    notes.append("Peers: xatlas through its Python module in this process; gltf-transform "
                 "(xatlas in WebAssembly) as a command, start-up included.")
    return figure("unwrap: speed against distortion", "seconds per million triangles",
                  "mean area stretch - 1", series, notes)


def figure_encode(res: dict[str, Any]) -> Any:
    """Encode time (mips included) against level 0's mean angle: one point per format and
    encoder setting, BC7 by preset along a line, and nvcompress's BC5 (the peer)."""
    rows = res["rows"]
    series = []
    for i, fmt in enumerate(dict.fromkeys(r["format"] for r in rows)):
        rs = [r for r in rows if r["format"] == fmt]
        series.append(Series(fmt, [r["seconds"] for r in rs],
                             [positive(r["mean_deg"], 1e-4) for r in rs],
                             point_labels=[r["setting"].removesuffix(" (default)") + (
                                 "*" if r["setting"].endswith("(default)") else "")
                                 if fmt == "bc7" else fmt for r in rs],
                             line=len(rs) > 1, color=f"C{i}"))
    peer = res.get("peers", {}).get("nvcompress")
    notes = _absent(peer)
    if peer and peer.get("seconds"):
        series.append(Series("nvcompress -bc5 -normal, whole command", [peer["seconds"]],
                             [positive(peer["mean_deg"], 1e-4)], point_labels=["NVTT bc5"],
                             peer=True))
        notes.append("nvcompress is timed as a whole command (start-up, PNG read, DDS write); "
                     "nmbake in process, and as a whole command (squares).")
    process = res.get("process") or []
    if process:
        series.append(Series("nmbake encode bc5, whole command", [r["seconds"] for r in process],
                             [positive(r["mean_deg"], 1e-4) for r in process],
                             point_labels=["measured" if "no-measure" not in r["setting"]
                                           else "--no-measure" for r in process],
                             marker="s", color="C0"))
    notes.append(f"{res['map']}; full mip chains. bc7 runs through ispc-texcomp's presets "
                 "(* the default).")
    return figure("encode: speed against accuracy",
                  f"seconds (mips and encoding, best of {res['repeats']})",
                  "mean angle at level 0 (degrees, z rebuilt)", series, notes)
