"""Helpers every measurement uses: medians, timing, the machine's description, the printed table."""

import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
from pxr import Usd


def median(xs):
    return float(statistics.median(xs))


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t, out


def load_average():
    """The 1-minute load average (how busy the shared machine was), None where the OS has none."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def cpu_model():
    """The CPU's model name (Linux /proc/cpuinfo), else the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def environment():
    env = {"python": platform.python_version(), "numpy": np.__version__,
           "usd": ".".join(map(str, Usd.GetVersion())), "cpus": os.cpu_count(),
           "platform": platform.platform(), "cpu": cpu_model(),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_start": load_average()}
    try:
        import numba
        env["numba"] = numba.__version__
    except ImportError:
        pass
    try:
        import scipy
        env["scipy"] = scipy.__version__
    except ImportError:
        pass
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        env["numpy_blas"] = f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except Exception:  # older numpy: no dict mode
        pass
    try:
        import threadpoolctl
        env["threadpools"] = [{k: p.get(k) for k in ("internal_api", "version", "num_threads")}
                              for p in threadpoolctl.threadpool_info()]
    except ImportError:
        env["threadpools"] = "threadpoolctl not installed"
    try:
        here = Path(__file__).resolve().parent.parent
        git = ["git", "-C", str(here)]
        head = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(git + ["status", "--porcelain", "--", "usdhair"], capture_output=True,
                               text=True).stdout.strip()
        env["commit"] = head + (" (usdhair/ modified)" if dirty else "") if head else "?"
    except OSError:
        env["commit"] = "?"
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        if var in os.environ:
            env[var] = os.environ[var]
    return env


def print_table(rows):
    w0, w1, w2 = (max(len(r[k]) for r in rows) for k in range(3))
    print()
    print(f"{'figure':<{w0}}  {'measured':>{w1}}  {'target':<{w2}}  result")
    print("-" * (w0 + w1 + w2 + 12))
    for a, v, t, ok in rows:
        print(f"{a:<{w0}}  {v:>{w1}}  {t:<{w2}}  {ok}".rstrip())


def profile(prim, frame, top=30):
    """cProfile PrimResolver.__init__ and PrimResolver.points(frame); print the top entries."""
    import cProfile
    import io as _io
    import pstats

    from usdhair.resolver import PrimResolver

    for label, code in (("PrimResolver.__init__", lambda: PrimResolver(prim)),):
        pr = cProfile.Profile()
        pr.enable()
        r = code()
        pr.disable()
        _print_profile(label, pr, top, pstats, _io)
    r.points(frame)  # warm
    pr = cProfile.Profile()
    pr.enable()
    r.points(frame)
    pr.disable()
    _print_profile(f"PrimResolver.points({frame})", pr, top, pstats, _io)


def _print_profile(label, pr, top, pstats, _io):
    s = _io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("cumulative").print_stats(top)
    print(f"\n===== cProfile: {label} (sorted by cumulative time) =====")
    print(s.getvalue().rstrip())


def profile_points(r, frame, label, top=25):
    """cProfile one PrimResolver.points(frame) (already warm), sorted by internal time."""
    import cProfile
    import io as _io
    import pstats

    pr = cProfile.Profile()
    pr.enable()
    r.points(frame)
    pr.disable()
    s = _io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    print(f"\n===== cProfile: {label}: PrimResolver.points({frame}) (sorted by internal time) =====")
    print(s.getvalue().rstrip())

