"""AOT (C++/nanobind) transfer vs numba interpolation._transfer: bits and speed, one process, interleaved."""
import sys, time, numpy as np
import numba
import usdhair
import _aot_transfer
from usdhair import resolver, stage as io
from usdhair.kernels import interpolation as I
threads = int(sys.argv[1])  # numba threads (and OMP_NUM_THREADS for the AOT kernel)
numba.set_num_threads(threads)
import os
for name in ("grid", "curly"):
    st = io.open_stage(f"{sys.argv[2]}/{name}.usdc"); prim = list(io.render_prims(st, []))[0]
    r = resolver.PrimResolver(prim); t = r.transfer
    table = t.table(r.guide_points(5.0))
    tab = I.pack_table(table)
    rows = np.ascontiguousarray(t.lookup.rows.T)
    frac = np.zeros(0, np.float32) if t.lookup.frac is None else np.ascontiguousarray(t.lookup.frac, np.float32)
    w = np.ascontiguousarray(r.engine.constant)
    a = np.empty((len(rows), 3), np.float32); b = np.empty_like(a)
    I._transfer(tab, rows, frac, t.offsets, w, a)
    _aot_transfer.transfer(tab, rows, frac, t.offsets, w, b)
    print(name, "bits:", "same" if a.tobytes() == b.tobytes() else "DIFF %g" % np.abs(a - b).max())
    clock = time.process_time if threads == 1 else time.perf_counter
    tn, tc = [], []
    for _ in range(9):
        c = clock(); I._transfer(tab, rows, frac, t.offsets, w, a); tn.append(clock() - c)
        c = clock(); _aot_transfer.transfer(tab, rows, frac, t.offsets, w, b); tc.append(clock() - c)
    print(f"{name} threads={threads}: numba {np.median(tn)*1e3:.1f} ms  aot {np.median(tc)*1e3:.1f} ms  aot/numba {np.median(tc)/np.median(tn):.2f}")
