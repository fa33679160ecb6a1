"""usdhair benchmark: the standard case of DESIGN.md, "Performance budget".

    python benchmarks/bench.py [--hairs 100000 --hair-cvs 32 --guides 1000 --guide-cvs 32
                                --frames 10 --repeat 5 --json PATH --profile
                                --no-controls --no-collision --no-pops --scaling --peer]

Builds a shot in a temporary folder (one .usdc: animated guides with HairGuidesAPI and a
uniform clump id, render hairs with HairInterpolationAPI -> guides, on a head-like cap),
then times binding, per-frame interpolation, end-to-end resolve and peak memory (and, on
copies of the shot, the dynamic controls and collision resolution), and prints them next to
the DESIGN targets. With --pops (default) it also resolves every frame of both bundled samples
with each control on and off and prints the pop table of DESIGN.md "Temporal stability". A
benchmark, never a test: it always exits 0 (unless the arguments are bad or the run itself crashes).
`python -m benchmarks.report FIGURES.json` renders docs/benchmarks.md from --json's figures.
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):  # `python benchmarks/bench.py`: import the package from the repository root
    _HERE = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
    sys.path.insert(0, str(_HERE.parent))

from benchmarks import collision, controls, e2e, engine_rows, farm, frame, motion_blur, peer, pops, scaling  # noqa: E402
from benchmarks.common import environment, load_average, print_table, timed  # noqa: E402
from benchmarks.shot import build_stage  # noqa: E402

# The optional measurements, in the order they run and print (peer last: its ratios use the others).
# Each module has FLAG (its --flag and its key in the figures), run(args, stage_path, folder) -> dict
# and rows(figures) -> [(figure, measured, target, PASS/MISS/"")]; a flag's help is HELP with DEFAULT
# (on: --flag/--no-flag; off: --flag), or the module's own add_argument(parser).
MEASUREMENTS = [controls, collision, pops, scaling, motion_blur, engine_rows, peer]


def bench(args, argv):
    res = {"config": {k: getattr(args, k) for k in ("hairs", "hair_cvs", "guides", "guide_cvs", "frames",
                                                     "repeat", "stage_frames")},
           "argv": argv, "env": environment()}
    env = res["env"]
    print(f"usdhair benchmark: {args.hairs:,} hairs x {args.hair_cvs} CVs "
          f"({args.hairs * args.hair_cvs / 1e6:.1f}M points/frame), {args.guides:,} guides x {args.guide_cvs} CVs, "
          f"stage frames 1-{args.stage_frames}, repeat {args.repeat}")
    print(f"python {env['python']}, numpy {env['numpy']} ({env.get('numpy_blas', '?')}), "
          f"scipy {env.get('scipy', '?')}, usd {env['usd']}, {env['cpus']} cpus, commit {env['commit']}; "
          f"threadpools: {env['threadpools']}")
    sys.stdout.flush()

    tmp = tempfile.TemporaryDirectory(prefix="usdhair-bench-", dir=args.tmpdir)
    folder = Path(tmp.name)
    stage_path = folder / "shot.usdc"
    t, facts = timed(build_stage, stage_path, args.hairs, args.hair_cvs, args.guides, args.guide_cvs,
                     args.stage_frames)
    if args.curly:  # the render hairs curled: off the guides' parameter grid (engine_rows.curl_stage)
        stage_path = engine_rows.curl_stage(stage_path, folder / "curly.usdc")
    res["build"] = {"seconds": t, **facts}
    print(f"built {stage_path.name} in {t:.1f} s ({facts['stage_bytes'] / 2**20:.0f} MiB, {facts['clumps']} clumps)")
    sys.stdout.flush()
    res.update(frame.run(args, stage_path, folder))
    res.update(e2e.run(args, stage_path, folder))
    for m in MEASUREMENTS:
        if getattr(args, m.FLAG):
            res[m.FLAG] = m.run(args, stage_path, folder)
    tmp.cleanup()
    res["env"]["load_end"] = load_average()
    report(res)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=float) + "\n")
        print(f"figures written to {args.json}; render docs/benchmarks.md with: python -m benchmarks.report {args.json}")


TITLES = {"frame": "Setup and per-frame interpolation", "e2e": "End to end", "controls": "Dynamic controls",
          "collision": "Collision", "pops": "Pops (temporal stability)",
          "scaling": "Seconds per frame against hair count", "motion_blur": "Motion blur", "peer": "Against Blender (the peer)"}


def sections(res):
    """[(key, title, rows)] of every section the figures hold, in order: the printed report and
    docs/benchmarks.md (benchmarks/report.py)."""
    out = [("frame", frame.frame_rows(res)), ("e2e", e2e.e2e_rows(res))]
    out += [(m.FLAG, m.rows(res)) for m in MEASUREMENTS if m.FLAG in res]
    return [(key, TITLES.get(key, key), rows) for key, rows in out]


def report(res):
    for _, _, rows in sections(res):
        print_table(rows)
    print("(medians are over the repeats/frames named; the machine is shared, so expect noise)")


def parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hairs", type=int, default=100_000)
    p.add_argument("--hair-cvs", type=int, default=32)
    p.add_argument("--guides", type=int, default=1_000)
    p.add_argument("--guide-cvs", type=int, default=32)
    p.add_argument("--frames", type=int, default=10, help="frames for per-frame timing and the end-to-end run")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--stage-frames", type=int, default=48, help="animated frames on the stage (at least 40)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--profile", action="store_true", help="print cProfile of PrimResolver.__init__ and points()")
    for m in MEASUREMENTS:
        if hasattr(m, "add_argument"):
            m.add_argument(p)
        elif m.DEFAULT:
            p.add_argument(f"--{m.FLAG}", action=argparse.BooleanOptionalAction, default=True, help=m.HELP)
        else:
            p.add_argument(f"--{m.FLAG}", action="store_true", help=m.HELP)
    p.add_argument("--tmpdir", help="where to build the shot (default: the system temp folder)")
    p.add_argument("--curly", action="store_true", help="curl the render hairs: off the guides' parameter grid, "
                                                        "the engine's between-grid-samples pass")
    p.add_argument("--farm", action="store_true",
                   help="only the farm figures: 1 process vs a local Dask cluster of 2 workers (wall, CPU, "
                        "per-chunk setup) over --farm-frames frames in 2 chunks")
    p.add_argument("--farm-frames", type=int, default=12, help="frames for --farm (default 12)")
    return p


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        _, stage_path, out_path, start, end = argv
        e2e.child_main(stage_path, out_path, int(start), int(end))
        return 0
    p = parser()
    args = p.parse_args(argv)
    args.stage_frames = max(args.stage_frames, 40, args.frames)
    args.stage_frames_start = 1
    if min(args.hairs, args.guides, args.repeat, args.frames) < 1 or min(args.hair_cvs, args.guide_cvs) < 2:
        p.error("counts must be positive and CV counts at least 2")
    if args.farm:
        farm.run(args)
        return 0
    bench(args, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
