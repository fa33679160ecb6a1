"""Render docs/benchmarks.md (and its plots, docs/images/bench_*.svg) from the figures bench.py --json wrote.

    python -m benchmarks.report FIGURES.json      # also copies FIGURES.json to docs/benchmarks.json

With no argument it renders again from docs/benchmarks.json (a test checks the page is current).
The tables are the rows bench.py prints; the plots are plain SVG written here (no plotting library).
"""

import json
import math
import shutil
import sys
from pathlib import Path

if __package__ in (None, ""):  # `python benchmarks/report.py`: import the package from the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import bench  # noqa: E402

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGE, FIGURES = DOCS / "benchmarks.md", DOCS / "benchmarks.json"
PLOTS = {"scaling": "images/bench_scaling.svg", "collision": "images/bench_collision.svg"}
STANDARD_HAIRS = 100_000
COMMAND = "python -m benchmarks.report"


def _cell(text):
    text = str(text)
    indent = len(text) - len(text.lstrip(" "))
    return "&emsp;" * (indent // 2) + text.strip().replace("|", "\\|")


def table(rows):
    lines = ["| figure | measured | target | result |", "|---|---|---|---|"]
    return lines + ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]


def _ticks(hi, n=5):
    """Round tick values from 0 to at least hi, about n steps."""
    raw = (hi or 1.0) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return [i * step for i in range(math.ceil(hi / step - 1e-9) + 1)]


def _label(v):
    return f"{v:,.0f}" if abs(v) >= 10 or v == int(v) else f"{v:.2g}"


COLOURS = ("#3465a4", "#cc6600")


def svg_plot(series, xlabel, ylabel, title, line=True):
    """A small scatter (or line) plot as SVG text, axes from 0: series {label: [(x, y)]} (a legend when
    there are several) or one list of points."""
    series = series if isinstance(series, dict) else {"": series}
    w, h, left, right, top, bottom = 560, 340, 70, 20, 36, 50
    xs = [p[0] for pts in series.values() for p in pts]
    ys = [p[1] for pts in series.values() for p in pts]
    xt, yt = _ticks(max(xs) * 1.05), _ticks(max(ys) * 1.1)
    xmax, ymax = xt[-1], yt[-1]

    def X(v):
        return left + (w - left - right) * v / xmax

    def Y(v):
        return h - bottom - (h - top - bottom) * v / ymax

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
           'font-family="sans-serif" font-size="12">',
           f'<rect width="{w}" height="{h}" fill="white"/>',
           f'<text x="{w / 2}" y="20" text-anchor="middle" font-size="14">{title}</text>']
    for v in xt:
        out.append(f'<line x1="{X(v):.1f}" y1="{Y(0):.1f}" x2="{X(v):.1f}" y2="{Y(ymax):.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{X(v):.1f}" y="{Y(0) + 16:.1f}" text-anchor="middle">{_label(v)}</text>')
    for v in yt:
        out.append(f'<line x1="{X(0):.1f}" y1="{Y(v):.1f}" x2="{X(xmax):.1f}" y2="{Y(v):.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{X(0) - 6:.1f}" y="{Y(v) + 4:.1f}" text-anchor="end">{_label(v)}</text>')
    out.append(f'<text x="{(X(0) + X(xmax)) / 2:.1f}" y="{h - 12}" text-anchor="middle">{xlabel}</text>')
    out.append(f'<text x="16" y="{(Y(0) + Y(ymax)) / 2:.1f}" text-anchor="middle" '
               f'transform="rotate(-90 16 {(Y(0) + Y(ymax)) / 2:.1f})">{ylabel}</text>')
    for k, (label, points) in enumerate(series.items()):
        colour = COLOURS[k % len(COLOURS)]
        if line and len(points) > 1:
            path = " ".join(f"{X(x):.1f},{Y(y):.1f}" for x, y in sorted(points))
            out.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>')
        out += [f'<circle cx="{X(x):.1f}" cy="{Y(y):.1f}" r="4" fill="{colour}"/>' for x, y in points]
        if label:
            out.append(f'<circle cx="{left + 16}" cy="{top + 10 + 18 * k}" r="4" fill="{colour}"/>')
            out.append(f'<text x="{left + 26}" y="{top + 14 + 18 * k}">{label}</text>')
    return "\n".join(out + ["</svg>"]) + "\n"


def plots(res):
    """{key: SVG text} for the plots the figures allow."""
    out = {}
    s = res.get("scaling")
    if s and len(s.get("hairs", [])) >= 2:
        lines = {"wall": list(zip(s["hairs"], s["points_median"]))}
        if s.get("points_cpu_median"):
            lines["CPU, all threads"] = list(zip(s["hairs"], s["points_cpu_median"]))
        out["scaling"] = svg_plot(lines if len(lines) > 1 else lines["wall"], f"render hairs (x {s['cvs_per_hair']} CVs)",
                                  "seconds per frame", "points(frame), base shot: seconds per frame against hairs")
    c = res.get("collision")
    if c and "added_per_frame" in c:
        pts = [(p["before"], a) for p, a in zip(c["per_frame"], c["added_per_frame"])]
        out["collision"] = svg_plot(pts, "render CVs colliding before resolution, per frame",
                                    "seconds the pass adds", "collision cost against colliding CVs (rod case)",
                                    line=False)
    return out


def _argv(argv):
    """bench.py's arguments as run, with the --json path shown as figures.json (where it went is no concern)."""
    out = list(argv)
    for i, a in enumerate(out):
        if a == "--json" and i + 1 < len(out):
            out[i + 1] = "figures.json"
        elif a.startswith("--json="):
            out[i] = "--json=figures.json"
    return out


def machine(res):
    env, cfg = res["env"], res["config"]
    lines = [f"Made on {env.get('date', '?')} from commit `{env.get('commit', '?')}` on {env.get('cpu', '?')}, "
             f"{env.get('cpus', '?')} CPUs ({env.get('platform', '?')}); Python {env.get('python')}, numpy "
             f"{env.get('numpy')}, numba {env.get('numba', '?')}, USD {env.get('usd')}.", "",
             f"Shot: {cfg['hairs']:,} render hairs x {cfg['hair_cvs']} CVs, {cfg['guides']:,} guides x "
             f"{cfg['guide_cvs']} CVs; timings are medians over {cfg['frames']} frames x {cfg['repeat']} repeats. "
             f"Command: `python benchmarks/bench.py {' '.join(_argv(res.get('argv') or []))}`."]
    if env.get("load_start") is not None:
        lines += ["", f"The machine's load average was {env['load_start']:.1f} at the start and "
                  f"{env.get('load_end') or float('nan'):.1f} at the end ({env.get('cpus', '?')} CPUs)."]
    if cfg["hairs"] < STANDARD_HAIRS:
        lines += ["", f"**A reduced run** ({cfg['hairs']:,} hairs, not the standard {STANDARD_HAIRS:,}): the "
                  "DESIGN budgets (the targets below) are for the standard case, so read the PASS/MISS column as "
                  "indicative only."]
    return lines


def render(res):
    """-> (the page's markdown, {relative SVG path: SVG text})."""
    svgs = plots(res)
    lines = ["# Benchmarks", "",
             "The measured figures of the standard case (DESIGN.md, \"Performance budget\") on one machine, for "
             "looking up what a frame, the setup, the controls and collision cost. Generated from the "
             f"benchmark's JSON by `{COMMAND}`; do not edit (how to regenerate: the end of this page).", ""]
    lines += machine(res)
    lines += ["", "The machine is shared and its speed varies between hours: compare figures of one run, and "
              "prefer the ratios to Blender's frame (B), which are measured in the same run. How the engine and "
              "the collision pass work: `docs/explanation/performance.md`, `docs/explanation/collision.md`."]
    for key, title, rows in bench.sections(res):
        lines += ["", f"## {title}", ""]
        if key in svgs:
            lines += [f"![{title}]({PLOTS[key]})", ""]
        lines += table(rows)
    lines += ["", "## Regenerate", "", "The full standard case, with the peer (Blender 5.0 as a Python module; "
              "several minutes to an hour on a shared 2-core machine):", "", "```",
              "USDHAIR_BPY_PYTHON=/path/to/bpy/python python benchmarks/bench.py --peer --scaling --json figures.json",
              "python -m benchmarks.report figures.json   # writes docs/benchmarks.md, docs/benchmarks.json and "
              "the plots", "```", "", "`benchmarks/README.md` says what every figure is."]
    return "\n".join(lines) + "\n", {PLOTS[k]: v for k, v in svgs.items()}


def write(res):
    page, svgs = render(res)
    PAGE.write_text(page)
    for rel, text in svgs.items():
        (DOCS / rel).write_text(text)
    return [PAGE, *(DOCS / rel for rel in svgs)]


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    source = Path(argv[0]) if argv else FIGURES
    res = json.loads(source.read_text())
    if source.resolve() != FIGURES.resolve():
        shutil.copyfile(source, FIGURES)
    for path in write(res):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
