"""Scale-out over frames: frame chunks published as one USD value-clip set.

A chunk is an ordinary resolve output of its frame range (``usdhair resolve --frames A-B``).
``stitch`` publishes chunks as an explicit clip set (``UsdUtils.StitchClips`` over the render
prims' common ancestor: OUT, OUT.topology.usda, OUT.manifest.usda), atomically and only when
the chunks tile the range exactly. ``resolve_chunked`` runs the chunks as Dask distributed
tasks and stitches them; ``plan`` prints the same work as command lines for a farm scheduler.

Re-runs never overwrite chunk files: every chunked run (and every plan) writes its chunks into
a new version folder ``OUT.chunks/vNNN/`` beside OUT, and the stitch that renames OUT into
place last switches readers from the old version to the new one. An open stage keeps reading
the old version until it reloads. Versions older than the previous one are pruned after a
chunked resolve publishes.
"""

import json
import os
import re
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Tf, UsdUtils, Vt

from . import paths
from . import stage as io
from .errors import UsdHairError
from .motion import LAYER_KEY, Motion, code
from .output import AtomicLayer
from .validation import OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX  # what a chunk is, what stitch writes

TOPOLOGY_DOC = "usdhair stitch: clip topology"
CHUNK_EXT = ".usdc"
KEEP_VERSIONS = 2

# AtomicLayer's temporary files: ".{stem}.{pid}.tmp{suffix}" beside the final path.
_TEMP = re.compile(r"^\.(?P<stem>.+)\.(?P<pid>\d+)\.tmp(?P<suffix>\..+)?$")
_VERSION = re.compile(r"^v(\d{3,})$")


# ---- paths ------------------------------------------------------------------------------------

def sidecars(output):
    """(topology, manifest) paths StitchClips writes beside `output`."""
    output = Path(output)
    return (output.with_name(UsdUtils.GenerateClipTopologyName(output.name)),
            output.with_name(UsdUtils.GenerateClipManifestName(output.name)))


def check_publish_paths(output, chunks=(), chunk_folder=None, stage=None):
    """Refuse, before any work, every path a stitch (or chunked resolve) would write that is wrong.

    output: the clip set to publish (.usda/.usdc/.usd); chunks: the chunk layers it will read;
    chunk_folder: where chunks will be written (created later), or None; stage: the input stage,
    whose layers are never written. Returns (output, topology, manifest) as absolute paths.
    (One place so that it can move to the shared path planner.)
    """
    output = Path(output).absolute()
    written = [output, *sidecars(output)]
    for path in written:
        if path.is_dir():
            raise UsdHairError(f"{path}: is a directory; give stitch an output file (OUT.usda)")
        if path.exists() and not os.access(path, os.W_OK):
            raise UsdHairError(f"{path}: exists and is not writable")
    if Sdf.FileFormat.FindByExtension(output.suffix.lstrip(".") or "none") is None:
        raise UsdHairError(f"{output}: not a USD file extension; use .usda, .usdc or .usd")
    folder = output.parent
    if not folder.is_dir():
        raise UsdHairError(f"{output}: output folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise UsdHairError(f"{output}: output folder {folder} is not writable")
    targets = {p.resolve(): p for p in written}
    for chunk in chunks:
        hit = targets.get(Path(chunk).absolute().resolve())
        if hit is not None:
            raise UsdHairError(f"{hit}: is also a chunk to stitch; publish to a new file")
    if chunk_folder is not None:
        chunk_folder = Path(chunk_folder).absolute()
        parent = next(p for p in [chunk_folder, *chunk_folder.parents] if p.exists())
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise UsdHairError(f"{chunk_folder}: chunk folder cannot be created ({parent} is not a writable folder)")
    if stage is not None:  # none of them a layer the stage reads, nor one another (the shared planner)
        paths.plan_outputs([stage], {"output layer": output, "clip topology": written[1], "clip manifest": written[2],
                                     "chunk folder": chunk_folder}, folders=("chunk folder",))
    return written[0], written[1], written[2]


def chunk_folder_of(output):
    """The folder beside `output` that holds its chunk versions: OUT.chunks/."""
    output = Path(output).absolute()
    return output.with_name(output.stem + ".chunks")


def new_version(output):
    """Create and return the next version folder OUT.chunks/vNNN/ (never an existing one)."""
    root = chunk_folder_of(output)
    root.mkdir(exist_ok=True)
    n = max([int(m.group(1)) for p in root.iterdir() if (m := _VERSION.match(p.name))], default=0)
    while True:
        n += 1
        folder = root / f"v{n:03d}"
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            continue  # another run took it


def prune_versions(output, keep=KEEP_VERSIONS):
    """Remove all but the `keep` newest version folders of output's chunks; returns the removed ones."""
    root = chunk_folder_of(output)
    if not root.is_dir():
        return []
    versions = sorted((int(m.group(1)), p) for p in root.iterdir() if (m := _VERSION.match(p.name)) and p.is_dir())
    removed = [p for _, p in versions[:-keep]] if keep > 0 else [p for _, p in versions]
    for p in removed:
        shutil.rmtree(p, ignore_errors=True)
    return removed


def chunk_ranges(frames, size):
    """[(a, b)] inclusive integer ranges of at most `size` frames tiling frames (a list of ints)."""
    if size < 1:
        raise UsdHairError(f"--chunk-size {size}: must be at least 1 frame")
    first, last = frames[0], frames[-1]
    return [(a, min(a + size - 1, last)) for a in range(first, last + 1, size)]


def chunk_path(folder, output, a, b):
    """The chunk layer of frames a-b in `folder`: STEM.A-B.usdc (frames zero-padded to 4)."""
    return Path(folder) / f"{Path(output).stem}.{a:04d}-{b:04d}{CHUNK_EXT}"


# ---- stale temporary files --------------------------------------------------------------------

def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def sweep_stale_temps(targets):
    """Remove the temporary files that killed writers of `targets` (final paths) left beside them.

    A temporary file is AtomicLayer's ".{stem}.{pid}.tmp{suffix}" of a target's name whose pid is
    not a live process here (a writer on another machine is not seen: run stitch after the chunk
    jobs finished). Returns the removed paths.
    """
    wanted = {}
    for t in targets:
        t = Path(t).absolute()
        wanted.setdefault(t.parent, set()).add(t.name)
    removed = []
    for folder, names in wanted.items():
        try:
            entries = list(folder.iterdir())
        except OSError:
            continue
        for p in entries:
            m = _TEMP.match(p.name)
            if m is None or f"{m.group('stem')}{m.group('suffix') or ''}" not in names:
                continue
            if int(m.group("pid")) == os.getpid() or _alive(int(m.group("pid"))):
                continue
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


# ---- chunks -----------------------------------------------------------------------------------

@dataclass
class Chunk:
    """What stitch needs to know of one chunk layer."""

    path: Path
    start: int
    end: int
    prims: tuple  # render prim paths (str) with points
    tcps: float
    fps: float
    motion: Motion = Motion()  # the motion-blur settings it was resolved with (customLayerData["usdhair"])
    first: float = 0.0  # its earliest and latest time sample (the frames, or with a shutter its subframes)
    last: float = 0.0


def read_chunk(path):
    """Open a chunk layer (an output of usdhair resolve) and check it is complete. -> Chunk."""
    path = Path(path).absolute()
    if not path.is_file():
        raise UsdHairError(f"{path}: chunk missing; resolve its frames again (usdhair resolve --frames A-B -o CHUNK)")
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Tf.ErrorException:
        layer = None
    if layer is None:
        raise UsdHairError(f"{path}: chunk unreadable (not a USD layer); resolve its frames again")
    if not layer.documentation.startswith(OUTPUT_DOC_PREFIX):
        raise UsdHairError(f"{path}: not a usdhair resolve output; stitch takes the layers of usdhair resolve --frames")
    if not (layer.HasStartTimeCode() and layer.HasEndTimeCode()):
        raise UsdHairError(f"{path}: no startTimeCode/endTimeCode; not a chunk of usdhair resolve")
    start, end = layer.startTimeCode, layer.endTimeCode
    if start != int(start) or end != int(end):
        raise UsdHairError(f"{path}: frames {start:g}-{end:g} are not whole frames")
    prims = []
    layer.Traverse(Sdf.Path.absoluteRootPath,
                   lambda p: prims.append(p.GetPrimPath()) if p.IsPrimPropertyPath() and p.name == "points" else None)
    if not prims:
        raise UsdHairError(f"{path}: no points; not a chunk of usdhair resolve")
    motion = Motion.from_layer(layer)
    times = [code(t) for t in motion.times(range(int(start), int(end) + 1))]
    for prim in prims:
        for name in ("points", "extent", "velocities")[:3 if motion.velocities else 2]:
            have = set(layer.ListTimeSamplesForPath(prim.AppendProperty(name)))
            missing = [t for t in times if t not in have]
            if missing:
                raise UsdHairError(f"{path}: {prim}.{name} has no sample at time {missing[0]:g} of {start:g}-{end:g}; "
                                   "the chunk is incomplete, resolve it again")
    return Chunk(path, int(start), int(end), tuple(sorted(str(p) for p in prims)),
                 float(layer.timeCodesPerSecond), float(layer.framesPerSecond), motion, times[0], times[-1])


def tile(chunks, frames=None):
    """Chunks sorted by frame, checked to tile their range (or `frames` (a, b)) with no gap or overlap,
    all of the same render prims and time metadata."""
    chunks = sorted(chunks, key=lambda c: (c.start, c.end))
    first = chunks[0]
    for c in chunks[1:]:
        if c.prims != first.prims:
            raise UsdHairError(f"{c.path}: holds prims {', '.join(c.prims)} but {first.path} holds "
                               f"{', '.join(first.prims)}; stitch chunks of one resolve")
        if (c.tcps, c.fps) != (first.tcps, first.fps):
            raise UsdHairError(f"{c.path}: timeCodesPerSecond/framesPerSecond {c.tcps:g}/{c.fps:g} but {first.path} "
                               f"has {first.tcps:g}/{first.fps:g}; resolve every chunk against the same shot")
        if c.motion != first.motion:
            raise UsdHairError(f"{c.path}: resolved with {c.motion.describe()} but {first.path} with "
                               f"{first.motion.describe()}; resolve every chunk with the same --shutter, "
                               "--motion-samples and --velocities")
    for prev, c in zip(chunks, chunks[1:]):
        if c.start <= prev.end:
            raise UsdHairError(f"{c.path}: frames {c.start}-{c.end} overlap {prev.path} ({prev.start}-{prev.end}); "
                               "give each frame to one chunk")
        if c.start > prev.end + 1:
            raise UsdHairError(f"frames {prev.end + 1}-{c.start - 1}: no chunk covers them (gap between {prev.path} "
                               f"and {c.path}); resolve them and stitch again")
        if c.first < prev.last:
            raise UsdHairError(f"{c.path}: its samples from {c.first:g} interleave with {prev.path}'s up to "
                               f"{prev.last:g} (a shutter open longer than a frame); resolve the shot as one layer")
    if frames is not None:
        a, b = frames
        if (a, b) != (chunks[0].start, chunks[-1].end):
            raise UsdHairError(f"--frames {a:g}-{b:g}: the chunks cover {chunks[0].start}-{chunks[-1].end}; "
                               "give the chunks of exactly that range")
    return chunks


def _clip_prim(prims):
    """The render prims' common ancestor (or the prim itself), where the clip set goes."""
    paths = [Sdf.Path(p) for p in prims]
    common = paths[0]
    for p in paths[1:]:
        common = common.GetCommonPrefix(p)
    if common == Sdf.Path.absoluteRootPath:
        raise UsdHairError(f"render prims {', '.join(prims)} share no root prim; a clip set lives on one prim "
                           "(stitch the prims of each root separately)")
    return common


def _relative(path, folder):
    rel = os.path.relpath(Path(path).absolute(), folder)
    return rel if rel.startswith("..") else f"./{rel}"


# ---- stitch -----------------------------------------------------------------------------------

@dataclass
class StitchReport:
    output: Path
    topology: Path
    manifest: Path
    chunks: list
    frames: tuple
    clip_prim: str
    swept: list = field(default_factory=list)


def stitch(output, chunk_paths, frames=None):
    """Publish chunk layers as one explicit value-clip set at `output` (plus its topology and manifest).

    frames: (a, b) the chunks must cover exactly, or None. Refuses (UsdHairError, nothing
    written, a previous output untouched) a missing or unreadable chunk, a gap, an overlap,
    chunks of different prims, time metadata or motion-blur settings (customLayerData["usdhair"]). With
    a shutter, each clip is active from its earliest subframe sample. The three files are written under temporary
    names and renamed, the result last. Returns a StitchReport.
    """
    if not chunk_paths:
        raise UsdHairError("stitch: no chunks given")
    output, topology, manifest = check_publish_paths(output, chunk_paths)
    seen = {}
    for p in chunk_paths:
        key = Path(p).absolute().resolve()
        if key in seen:
            raise UsdHairError(f"{p}: given twice; give each chunk once")
        seen[key] = p
    chunks = tile([read_chunk(p) for p in chunk_paths], frames)
    swept = sweep_stale_temps([output, topology, manifest, *chunk_paths])  # only once we publish
    first, last = chunks[0], chunks[-1]
    clip_prim = _clip_prim(first.prims)
    folder = output.parent
    written = []
    try:
        with AtomicLayer(output) as out:
            temp_topology, temp_manifest = sidecars(out.temp)
            written += [temp_topology, temp_manifest]
            ok = UsdUtils.StitchClips(out.layer, [str(c.path) for c in chunks], clip_prim, first.start, last.end)
            if not ok:
                raise UsdHairError(f"{output}: UsdUtils.StitchClips failed on {len(chunks)} chunks")
            layer = out.layer
            layer.subLayerPaths[:] = [_relative(topology, folder)]
            spec = layer.GetPrimAtPath(clip_prim)
            clips = dict(spec.GetInfo("clips"))
            default = dict(clips["default"])
            if first.motion.shutter is not None:  # each clip from its earliest sample on (StitchClips: its frame)
                default["active"] = Vt.Vec2dArray([(c.first, i) for i, c in enumerate(chunks)])
                default["times"] = Vt.Vec2dArray([(t, t) for c in chunks for t in (c.first, c.last)])
            default["assetPaths"] = Sdf.AssetPathArray([_relative(c.path, folder) for c in chunks])
            default["manifestAssetPath"] = Sdf.AssetPath(_relative(manifest, folder))
            clips["default"] = default
            spec.SetInfo("clips", clips)
            layer.timeCodesPerSecond, layer.framesPerSecond = first.tcps, first.fps
            if first.motion.active:  # what check reads of the set: the chunks' settings
                layer.customLayerData = {LAYER_KEY: Sdf.Layer.OpenAsAnonymous(str(first.path)).customLayerData[LAYER_KEY]}
            layer.startTimeCode, layer.endTimeCode = first.start, last.end
            layer.documentation = (f"{STITCH_DOC_PREFIX}{len(chunks)} chunk(s), frames {first.start}-{last.end}, "
                                   f"clip set on {clip_prim}")
            topo = Sdf.Layer.FindOrOpen(str(temp_topology))
            topo.documentation = TOPOLOGY_DOC
            if not topo.Save():
                raise UsdHairError(f"{topology}: saving the clip topology failed")
            os.replace(temp_topology, topology)
            os.replace(temp_manifest, manifest)
        # AtomicLayer renamed the result into place last
    except Tf.ErrorException as exc:
        raise UsdHairError(f"{output}: stitching failed ({str(exc).strip().splitlines()[-1]})") from None
    finally:
        for p in written:
            if p.exists():
                p.unlink()
    return StitchReport(output, topology, manifest, [c.path for c in chunks], (first.start, last.end),
                        str(clip_prim), swept)


# ---- chunked resolve on Dask distributed ------------------------------------------------------

def _distributed():
    try:
        import distributed
    except ImportError:
        raise UsdHairError("--chunk-size needs Dask distributed: pip install 'usdhair[farm]'") from None
    return distributed


def frames_of(stage_path, frames=None, prims=()):
    """The integer frames a resolve of stage_path would write (cheap: no resolver setup)."""
    stage = io.open_stage(stage_path)
    render = io.render_prims(stage, prims)
    frame_list = io.frame_range(stage, io.guides_of(render[0]), frames)
    for r in render[1:]:
        io.frame_range(stage, io.guides_of(r), (frame_list[0], frame_list[-1]))
    return stage, frame_list


_PREPARED = {}  # in a worker process: the last prepared stage, reused by the chunks that follow


def _stamp(stage):
    """(path, mtime, size) of every file the stage reads: changes when the shot is edited."""
    try:
        return tuple((layer.realPath, os.stat(layer.realPath).st_mtime_ns, os.stat(layer.realPath).st_size)
                     for layer in stage.GetUsedLayers() if layer.realPath)
    except OSError:
        return None


def _prepared(stage_path, prims, debug_primvars):
    """(stage, [PrimResolver]) of the shot's render prims, kept for the next chunk of the same
    unchanged shot. -> (prepared, reused). The stage stays alive with its resolvers (they hold
    its prims)."""
    from .resolver import PrimResolver

    key = (stage_path, tuple(prims), debug_primvars)
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is not None and hit[0] == _stamp(hit[1][0]):
        return hit[1], True
    _PREPARED.clear()
    stage = io.open_stage(stage_path)
    # A layer still in memory from an earlier chunk (Sdf's registry) would give the old shot:
    # re-read the ones whose file changed since.
    stage.Reload()
    prepared = stage, [PrimResolver(p) for p in io.render_prims(stage, prims)]
    _PREPARED[key] = (_stamp(stage), prepared)
    return prepared, False


def resolve_chunk(stage_path, chunk, start, end, prims=(), debug_primvars=False, motion=None):
    """Resolve frames start-end of stage_path into chunk (a Dask task; runs in a worker process).

    The worker keeps the setup (stage open, connectivity, binding, rest precompute) for its next
    chunk of the same shot, unless a file of the shot changed. Returns {"chunk", "frames",
    "seconds", "setup", "cpu", "setup_cpu", "reused", "collisions", ...}: wall seconds of the
    whole chunk and of its setup (0 when reused), and this process's CPU seconds for both."""
    from . import resolver

    began, cpu = time.perf_counter(), time.process_time()
    prepared, reused = _prepared(stage_path, prims, debug_primvars)
    setup, setup_cpu = time.perf_counter() - began, time.process_time() - cpu
    motion = motion or Motion()
    report = resolver.resolve(stage_path, chunk, frames=(start, end), prims=prims, debug_primvars=debug_primvars,
                              prepared=prepared, shutter=motion.shutter, motion_samples=motion.samples,
                              velocities=motion.velocities)
    return {"chunk": str(report.output), "frames": [start, end], "seconds": time.perf_counter() - began,
            "setup": 0.0 if reused else setup, "cpu": time.process_time() - cpu,
            "setup_cpu": 0.0 if reused else setup_cpu, "reused": reused, "collisions": report.collisions,
            "points_per_frame": report.points_per_frame, "prims": report.prims, "samples": report.samples,
            "warnings": report.warnings}


@dataclass
class FarmReport:
    """What a chunked resolve wrote (fields like resolver.Report's, plus the chunks)."""

    output: Path
    prims: list
    frames: list
    points_per_frame: int
    seconds: float
    collisions: list
    chunks: list  # per chunk: resolve_chunk's dict
    folder: Path
    layered: Path | None = None
    swept: list = field(default_factory=list)  # temp files of killed workers that stitch removed
    samples: int = 0
    warnings: list = field(default_factory=list)


def local_cluster(workers):
    """A LocalCluster of `workers` spawned single-threaded worker processes (numba's omp layer dies on
    fork), without dask's MALLOC_TRIM_THRESHOLD_ (it more than doubles the setup's CPU)."""
    import logging

    import dask

    distributed = _distributed()
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)


def resolve_chunked(stage_path, output, chunk_size, frames=None, prims=(), workers=None, scheduler=None,
                    progress=False, debug_primvars=False, layer_onto=None, stats=None, retries=1, shutter=None,
                    motion_samples=None, velocities=False):
    """Resolve in frame chunks of `chunk_size` as Dask tasks and stitch them into `output`.

    Chunks go to a new version folder OUT.chunks/vNNN/ (see the module doc); a failed chunk is
    retried `retries` times; then `output` (a clip set) is published with stitch. workers: the
    size of a local cluster (default 2); scheduler: the address of a running one instead (its
    workers must see the same paths); shutter, motion_samples, velocities: as resolver.resolve
    (each chunk computes the points its edge velocities need beyond its frames). Returns a FarmReport.
    """
    from .output import write_layered_root
    from .resolver import Progress, layered_root_path

    motion = Motion.of(shutter, motion_samples, velocities)
    motion.check_chunkable()
    distributed = _distributed()
    began = time.perf_counter()
    stage, frame_list = frames_of(stage_path, frames, prims)
    output = Path(output).absolute()
    check_publish_paths(output, chunk_folder=chunk_folder_of(output), stage=stage)
    shot = io.open_stage(layer_onto) if layer_onto is not None else None
    planned = paths.plan_outputs(
        [stage, shot], {"output layer": output, "--stats file": stats,
                        "--layer-onto root": None if shot is None else layered_root_path(output, layer_onto)},
        files=("--stats file",))
    stats, layered = planned.get("--stats file"), planned.get("--layer-onto root")
    if workers is not None and workers < 1:
        raise UsdHairError(f"--workers {workers}: must be at least 1")
    ranges = chunk_ranges(frame_list, chunk_size)
    folder = new_version(output)
    stage_path = str(Path(stage_path).absolute())
    bar = Progress(len(frame_list), f"resolving {len(ranges)} chunk(s)", progress)
    cluster, published = None, False
    try:
        if scheduler is None:
            workers = 2 if workers is None else workers
            try:
                cluster = local_cluster(workers)
            except RuntimeError as exc:
                raise UsdHairError(f"--workers {workers}: the local Dask cluster did not start ({exc})") from None
            client = distributed.Client(cluster)
        else:
            try:
                client = distributed.Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise UsdHairError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            futures = {client.submit(resolve_chunk, stage_path, str(chunk_path(folder, output, a, b)), a, b,
                                     list(prims), debug_primvars, motion, retries=retries, pure=False): (a, b)
                       for a, b in ranges}
            results, done = [], 0
            for fut in distributed.as_completed(futures):
                a, b = futures[fut]
                try:
                    results.append(fut.result())
                except UsdHairError as exc:
                    raise UsdHairError(f"chunk {a}-{b}: {exc}") from None
                except Exception as exc:  # a worker died twice, or the task failed past its retries
                    raise UsdHairError(f"chunk {a}-{b} failed after {retries} retr{'y' if retries == 1 else 'ies'}: "
                                       f"{type(exc).__name__}: {exc}") from None
                done += b - a + 1
                bar.update(done)
        results.sort(key=lambda r: r["frames"][0])
        stitched = stitch(output, [r["chunk"] for r in results], (frame_list[0], frame_list[-1]))
        published = True
    finally:
        if cluster is not None:
            cluster.close()
        if not published:  # nothing refers to this version: drop it (and the chunks that did finish)
            shutil.rmtree(folder, ignore_errors=True)
    prune_versions(output)
    if layer_onto is not None:
        write_layered_root(layered, output, shot)
    collisions = [c for r in results for c in r["collisions"]]
    if stats is not None:
        paths.write_text(stats, json.dumps({"output": str(output), "frames": frame_list, "collisions": collisions},
                                           indent=1) + "\n", "--stats file")
    return FarmReport(output, results[0]["prims"], frame_list, results[0]["points_per_frame"],
                      time.perf_counter() - began, collisions, results, folder,
                      layered, stitched.swept, sum(r["samples"] for r in results),
                      list(dict.fromkeys(w for r in results for w in r["warnings"])))


# ---- plan -------------------------------------------------------------------------------------

def _program():
    """How to run usdhair as printed: the console script beside this Python, else python -m usdhair."""
    script = Path(sys.executable).with_name("usdhair")
    return [str(script)] if script.exists() else [sys.executable, "-m", "usdhair"]


def plan(stage_path, output, chunk_size, frames=None, prims=(), shutter=None, motion_samples=None, velocities=False):
    """The farm's work as command lines: one resolve per chunk, then the stitch.

    Reserves (creates) a new version folder for the chunks; shutter, motion_samples, velocities go on
    every chunk's command line. Returns a dict: "output", "folder",
    "frames" [a, b], "chunks" [{"frames", "output", "argv"}], "stitch" {"argv"}; argv are lists.
    """
    motion = Motion.of(shutter, motion_samples, velocities)
    motion.check_chunkable()
    stage, frame_list = frames_of(stage_path, frames, prims)
    output = Path(output).absolute()
    check_publish_paths(output, chunk_folder=chunk_folder_of(output), stage=stage)
    stage_path = str(Path(stage_path).absolute())
    ranges = chunk_ranges(frame_list, chunk_size)
    folder = new_version(output)
    prog, prim_args = _program(), [a for p in prims for a in ("--prim", p)]
    chunks = []
    for a, b in ranges:
        path = str(chunk_path(folder, output, a, b))
        chunks.append({"frames": [a, b], "output": path,
                       "argv": [*prog, "resolve", stage_path, "--frames", f"{a}-{b}", "-o", path, *prim_args,
                                *motion.argv()]})
    stitch_argv = [*prog, "stitch", str(output), *(c["output"] for c in chunks),
                   "--frames", f"{frame_list[0]}-{frame_list[-1]}"]
    return {"output": str(output), "folder": str(folder), "frames": [frame_list[0], frame_list[-1]],
            "chunk_size": chunk_size, "chunks": chunks, "stitch": {"argv": stitch_argv}}


def shell_lines(planned):
    """The plan as shell lines: the chunks' resolves, then the stitch."""
    return [shlex.join(c["argv"]) for c in planned["chunks"]] + [shlex.join(planned["stitch"]["argv"])]
