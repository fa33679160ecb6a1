import sys, time
t0 = time.perf_counter()
import numpy as np
t1 = time.perf_counter()
which = sys.argv[1]
tab = np.zeros((8, 16), np.float32); rows = np.zeros((4, 3), np.int32); frac = np.zeros(4, np.float32)
off = np.zeros((3, 3, 4), np.float32); w = np.full((3, 4), 1 / 3, np.float32); out = np.empty((4, 3), np.float32)
if which == "numba":
    from usdhair.kernels import interpolation as I
    t2 = time.perf_counter()
    I._transfer(tab, rows, frac, off, w, out)
else:
    import _aot_transfer
    t2 = time.perf_counter()
    _aot_transfer.transfer(tab, rows, frac, off, w, out)
t3 = time.perf_counter()
print(f"{which}: import {t2 - t1:.3f} s, first call {t3 - t2:.3f} s, total after numpy {t3 - t1:.3f} s")
