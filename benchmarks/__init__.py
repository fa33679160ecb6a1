"""usdhair's benchmark as a package: one module per concern.

shot (the standard case and what the measurements author on copies of it), common (medians, timing,
the machine, the printed table), frame (setup and points(frame) in process), e2e (resolve in fresh
processes, memory), controls, collision, pops, scaling, peer (Blender), farm (Dask chunks), report
(docs/benchmarks.md from the JSON). bench.py is the command line: `python benchmarks/bench.py --help`.
"""
