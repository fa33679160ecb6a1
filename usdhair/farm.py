"""Scale-out over frames: frame chunks published as one USD value-clip set.

A chunk is an ordinary resolve output of its frame range (``usdhair resolve --frames A-B``).
``stitch`` publishes chunks as an explicit clip set (``UsdUtils.StitchClips`` over the render
prims' common ancestor: OUT, OUT.topology.usda, OUT.manifest.usda), atomically and only when
the chunks tile the range exactly. ``resolve_chunked`` runs the chunks as Dask distributed
tasks and stitches them; ``plan`` prints the same work as command lines for a farm scheduler.

Re-runs never overwrite chunk files: every chunked run (and every plan) writes its chunks into
a new version folder ``OUT.chunks/vNNN/`` beside OUT, and the stitch that renames OUT into
place last switches readers from the old version to the new one. An open stage keeps reading
the old version until it reloads. After a chunked resolve publishes, the versions nothing needs
are pruned (see "version folders" below and docs/farm.md).
"""

import json
import os
import re
import shlex
import shutil
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Tf, UsdUtils, Vt

from . import paths
from . import stage as io
from .errors import UsdHairError
from .motion import LAYER_KEY, Motion, code
from .output import IDENTITY, usdhair_data
from .validation import OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX  # what a chunk is, what stitch writes

TOPOLOGY_DOC = "usdhair stitch: clip topology"
CHUNK_EXT = ".usdc"

# AtomicLayer's temporary files: ".{stem}.{pid}.tmp{suffix}" beside the final path.
_TEMP = re.compile(r"^\.(?P<stem>.+)\.(?P<pid>\d+)\.tmp(?P<suffix>\..+)?$")
_VERSION = paths.VERSION_FOLDER


# ---- paths ------------------------------------------------------------------------------------

def sidecars(output):
    """(topology, manifest) paths StitchClips writes beside `output`."""
    output = Path(output)
    return (output.with_name(UsdUtils.GenerateClipTopologyName(output.name)),
            output.with_name(UsdUtils.GenerateClipManifestName(output.name)))


def check_publish_paths(output, chunks=(), versions=False, inputs=(), extra=None, files=()):
    """Refuse, before any work, every path a stitch (or chunked resolve) would write that is wrong.

    output: the clip set to publish (.usda/.usdc/.usd); chunks: the chunk layers it will read;
    versions: the run writes a version folder into OUT.chunks/ ("chunk folder"); inputs: the input stages,
    whose layers (and the value clips they compose) are never written; extra: more {role: path}
    of the run (--stats, --layer-onto root), `files` naming the plain-file roles among them.
    One call of the shared planner, paths.plan_outputs. Returns its {role: absolute Path}:
    "output layer", "clip topology", "clip manifest" (and the others given).
    """
    output = Path(output).expanduser().absolute()
    if output.is_dir():
        raise UsdHairError(f"{output}: is a directory; give an output file (OUT.usda)")
    topology, manifest = sidecars(output)
    targets = {p.resolve(): p for p in (output, topology, manifest)}
    for chunk in chunks:
        hit = targets.get(Path(chunk).absolute().resolve())
        if hit is not None:
            raise UsdHairError(f"{hit}: is also a chunk to stitch; publish to a new file")
    return paths.plan_outputs([*inputs, *chunks], {"output layer": output, "clip topology": topology,
                                                 "clip manifest": manifest,
                                                 "chunk folder": chunk_folder_of(output) if versions else None,
                                                 **(extra or {})},
                              files=files, folders=("chunk folder",))


def chunk_folder_of(output):
    """The folder beside `output` that holds its chunk versions: OUT.chunks/ (OUT without its
    extension: hair.usda and hair.usdc share hair.chunks/, and pruning keeps what either points to)."""
    output = Path(output).absolute()
    return output.with_name(output.stem + ".chunks")


# ---- version folders ----------------------------------------------------------------------------
#
# OUT.chunks/vNNN/ holds one run's chunks. A version folder is
# - published while a clip set beside OUT.chunks (STEM.usda, STEM.usdc or STEM.usd) points into it;
# - running while VERSION_MARK in it says {"state": "running"} with a live pid on this host
#   (dead when that pid is gone: a killed run's partial folder, swept by the next prune);
# - planned while VERSION_MARK says {"state": "planned"} (a `plan` reservation a farm fills in);
# - finished otherwise (stitch removes the mark when it publishes the folder's chunks).
# prune_versions deletes finished versions no set points to (but the one OUT pointed to before
# this publish, which open sessions may still read) and dead ones; never planned or running ones.

VERSION_MARK = ".usdhair-version.json"


def published_versions(root):
    """{version folder name: [the published clip sets pointing into it]} of chunk root OUT.chunks/."""
    root = Path(root).absolute()
    stem = root.name[:-len(".chunks")] if root.name.endswith(".chunks") else None
    found = {}
    if stem is None:
        return found
    for ext in paths.LAYER_EXTENSIONS:
        published = root.parent / f"{stem}{ext}"
        if not published.is_file():
            continue
        try:
            layer = Sdf.Layer.OpenAsAnonymous(str(published))  # never the registry's: it may be stale
        except Tf.ErrorException:
            continue
        if layer is None or not layer.documentation.startswith(STITCH_DOC_PREFIX):
            continue
        for asset in paths.clip_files(layer, anchor=published):
            folder = Path(os.path.normpath(asset)).parent
            if folder.parent == root and _VERSION.match(folder.name):
                found.setdefault(folder.name, []).append(published)
    return found


def published_chunk(path):
    """The published clip set whose version folder holds `path` (a would-be output), or None."""
    folder = Path(path).absolute().parent
    if not _VERSION.match(folder.name) or not folder.parent.name.endswith(".chunks"):
        return None
    sets = published_versions(folder.parent).get(folder.name)
    return sets[0] if sets else None


def version_state(folder):
    """"planned", "running", "dead" or "finished" (see above)."""
    try:
        mark = json.loads((Path(folder) / VERSION_MARK).read_text())
    except FileNotFoundError:
        return "finished"
    except (OSError, ValueError):
        return "running"  # unreadable: not ours to judge
    if mark.get("state") == "planned":
        return "planned"
    if mark.get("host") != socket.gethostname():
        return "running"  # another machine's run: it cannot be seen from here
    pid = int(mark.get("pid", 0))
    return "running" if pid > 0 and _alive(pid) else "dead"


def new_version(output, state="running"):
    """Create and return the next version folder OUT.chunks/vNNN/ (never an existing one), marked
    `state` ("running": by this process; "planned": reserved by plan)."""
    root = chunk_folder_of(output)
    root.mkdir(exist_ok=True)
    n = max([int(m.group(1)) for p in root.iterdir() if (m := _VERSION.match(p.name))], default=0)
    while True:
        n += 1
        folder = root / f"v{n:03d}"
        try:
            folder.mkdir()
            break
        except FileExistsError:
            continue  # another run took it
    mark = {"state": state} if state == "planned" else {"state": state, "pid": os.getpid(),
                                                        "host": socket.gethostname()}
    paths.write_text(folder / VERSION_MARK, json.dumps(mark) + "\n")
    return folder


def drop_version(folder):
    """Remove an unpublished version folder of this run, and OUT.chunks/ when that leaves it empty."""
    shutil.rmtree(folder, ignore_errors=True)
    try:
        Path(folder).parent.rmdir()
    except OSError:
        pass  # other versions are there


def prune_versions(output, keep=()):
    """Delete the version folders of output's chunks that nothing needs (see above); keep: version
    folder names kept too (what OUT pointed to before this publish). Returns the removed folders."""
    root = chunk_folder_of(output)
    if not root.is_dir():
        return []
    published = published_versions(root)
    removed = []
    for p in sorted(root.iterdir()):
        if not (_VERSION.match(p.name) and p.is_dir()) or p.name in published or p.name in keep:
            continue
        if version_state(p) in ("finished", "dead"):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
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
    identity: tuple = ()  # output.IDENTITY's values in the chunk's customLayerData["usdhair"]
    motion: Motion = Motion()  # the motion-blur settings it was resolved with (customLayerData["usdhair"])
    first: float = 0.0  # its earliest and latest time sample (the frames, or with a shutter its subframes)
    last: float = 0.0


def read_chunk(path):
    """Open a chunk layer (an output of usdhair resolve) and check it is complete. -> Chunk."""
    path = Path(path).absolute()
    if path.is_dir():
        raise UsdHairError(f"{path}: is a folder; give the chunk layers in it (e.g. {path}/*.usdc)")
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
    data = usdhair_data(layer)
    return Chunk(path, int(start), int(end), tuple(sorted(str(p) for p in prims)),
                 float(layer.timeCodesPerSecond), float(layer.framesPerSecond),
                 tuple(data.get(k) for k in IDENTITY), motion, times[0], times[-1])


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
        for key, mine, theirs in zip(IDENTITY, c.identity, first.identity):
            if mine != theirs:
                what = {"shot": "the shot", "points": "the render points", "rest": "the rest pose"}[key]
                said = ["none recorded (an older usdhair)" if v is None else v for v in (mine, theirs)]
                raise UsdHairError(f"{c.path}: {what} it was resolved from ({key}: {said[0]}) differs from "
                                   f"{first.path}'s ({said[1]}); stitch chunks of one resolve of one shot")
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
    planned = check_publish_paths(output, chunk_paths)
    output, topology, manifest = (planned[k] for k in ("output layer", "clip topology", "clip manifest"))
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
    temp = paths.temp_beside(output)
    temp_topology, temp_manifest = sidecars(temp)  # the names StitchClips gives them
    for t in (temp_topology, temp_manifest):
        paths.track(t)
    try:
        with paths.usd_errors(output, "writing the clip set", "output"):
            layer = Sdf.Layer.CreateNew(str(temp))
            ok = UsdUtils.StitchClips(layer, [str(c.path) for c in chunks], clip_prim, first.start, last.end)
            if not ok:
                raise UsdHairError(f"{output}: UsdUtils.StitchClips failed on {len(chunks)} chunks")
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
            # All three written in full before any is published: a failed save replaces nothing.
            for what, written in (("the clip topology", topo), ("the clip set", layer)):
                if not written.Save():
                    raise UsdHairError(f"{output}: saving {what} failed (the previous output is untouched)")
            if not temp_manifest.is_file():
                raise UsdHairError(f"{output}: UsdUtils.StitchClips wrote no manifest (the previous output is untouched)")
            del topo, layer
            os.replace(temp_topology, topology)
            os.replace(temp_manifest, manifest)
            os.replace(temp, output)  # the result last: readers switch to the new chunks here
    finally:
        for t in (temp, temp_topology, temp_manifest):
            paths.discard(t)
    for version in {c.path.parent for c in chunks}:  # published now: an ordinary version from here on
        if _VERSION.match(version.name):
            (version / VERSION_MARK).unlink(missing_ok=True)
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
    """The integer frames a resolve of stage_path would write (cheap: no resolver setup). Refuses
    render prims a clip set cannot hold (under two root prims) before any frame."""
    stage = io.open_stage(stage_path)
    render = io.render_prims(stage, prims)
    _clip_prim([str(r.GetPath()) for r in render])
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


def _chunk_task(*args):
    """resolve_chunk as a Dask task: a UsdHairError (bad input, a full disk: the same on any retry)
    comes back as {"error": message}, so Dask neither retries nor logs it."""
    try:
        return resolve_chunk(*args)
    except UsdHairError as exc:
        return {"error": str(exc)}


TIMEOUT = float(os.environ.get("USDHAIR_FARM_TIMEOUT", 30))  # seconds: connecting, and waiting for a worker
_ADDRESS = re.compile(r"^(?:(tcp|tls)://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def check_scheduler(address):
    """A Dask scheduler address tcp://HOST:PORT (tls:// or none: tcp) -> itself; UsdHairError otherwise."""
    found = _ADDRESS.match(address or "")
    if not found or not 0 < int(found[3]) < 65536:
        raise UsdHairError(f"--scheduler '{address}': not a scheduler address; give tcp://HOST:PORT "
                           "(e.g. tcp://farm01:8786)")
    return address


def quiet_dask(distributed):
    """Dask's loggers (here and in local workers) say nothing: failures reach the user as one line."""
    import logging
    import warnings

    warnings.filterwarnings("ignore", module=r"distributed(\.|$)")
    for name in ["distributed", "tornado", "bokeh", "asyncio",
                 *(n for n in logging.root.manager.loggerDict if n.startswith(("distributed.", "tornado.")))]:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def local_cluster(workers):
    """A LocalCluster of `workers` spawned single-threaded worker processes (numba's omp layer dies on
    fork), without dask's MALLOC_TRIM_THRESHOLD_ (it more than doubles the setup's CPU), without a
    dashboard and without log output. The workers ignore SIGINT: Ctrl-C stops this process, which
    closes them."""
    import logging
    import signal

    import dask

    distributed = _distributed()
    quiet_dask(distributed)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the worker processes spawned now
    try:
        with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                              "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            return distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                                            silence_logs=logging.CRITICAL + 1)
    finally:
        signal.signal(signal.SIGINT, previous)


def _bounded(call, seconds, what):
    """call() in a daemon thread; UsdHairError `what` if it has not returned within `seconds`."""
    import threading

    box = {}

    def run():
        try:
            box["value"] = call()
        except BaseException as exc:  # handed to the caller
            box["error"] = exc
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        raise UsdHairError(what)
    if "error" in box:
        raise box["error"]
    return box["value"]


def connect(distributed, scheduler, timeout=None):
    """A Client of the scheduler at `scheduler` with a worker, within `timeout` seconds each, or one line."""
    timeout = TIMEOUT if timeout is None else timeout
    check_scheduler(scheduler)
    quiet_dask(distributed)
    said = (f"--scheduler {scheduler}: no Dask scheduler answered within {timeout:g} s "
            "(is it a scheduler's address, e.g. tcp://host:8786, not its dashboard?)")
    try:
        client = _bounded(lambda: distributed.Client(scheduler, timeout=f"{timeout}s"),
                          timeout + 5, said)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsdHairError(f"--scheduler {scheduler}: cannot connect ({str(exc).splitlines()[0]})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close()
        raise UsdHairError(f"--scheduler {scheduler}: the scheduler has no worker (waited {timeout:g} s); start one "
                           f"(dask worker {scheduler} --nthreads 1) and run again") from None
    return client


def _gather(distributed, client, futures, retries, on_chunk):
    """Wait for every chunk future; each result to on_chunk(result, a, b); one UsdHairError line for the
    first that failed, or when the scheduler has had no worker for TIMEOUT seconds."""
    pending, lost = set(futures), None
    while pending:
        try:
            done, pending = distributed.wait(pending, timeout=2, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        if not done:
            if client.nthreads():
                lost = None
            elif lost is None:
                lost = time.monotonic()
            elif time.monotonic() - lost > TIMEOUT:
                raise UsdHairError(f"no Dask worker left for {TIMEOUT:g} s with {len(pending)} chunk(s) to do; "
                                   "start workers and run again")
            continue
        for fut in done:
            a, b = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # a worker died twice, or the task failed past its retries
                text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                raise UsdHairError(f"chunk {a}-{b} failed after {retries} retr{'y' if retries == 1 else 'ies'}: "
                                   f"{type(exc).__name__}{': ' + text if text else ''}") from None
            if "error" in result:
                raise UsdHairError(f"chunk {a}-{b}: {result['error']}")
            on_chunk(result, a, b)


def resolve_chunked(stage_path, output, chunk_size, frames=None, prims=(), workers=None, scheduler=None,
                    progress=False, debug_primvars=False, layer_onto=None, stats=None, retries=1, shutter=None,
                    motion_samples=None, velocities=False):
    """Resolve in frame chunks of `chunk_size` as Dask tasks and stitch them into `output`.

    Chunks go to a new version folder OUT.chunks/vNNN/ (see the module doc); a chunk that failed
    for another reason than bad input (UsdHairError) is retried `retries` times; then `output` (a
    clip set) is published with stitch and the versions nothing needs are pruned. workers: the
    size of a local cluster (default 2, at most one per chunk); scheduler: the address of a
    running one instead (its workers must see the same paths); shutter, motion_samples, velocities:
    as resolver.resolve (each chunk computes the points its edge velocities need beyond its frames).
    Returns a FarmReport.
    """
    from .output import write_layered_root
    from .resolver import Progress, layered_root_path

    motion = Motion.of(shutter, motion_samples, velocities)
    motion.check_chunkable()
    distributed = _distributed()
    began = time.perf_counter()
    if scheduler is not None:
        check_scheduler(scheduler)
    if workers is not None and workers < 1:
        raise UsdHairError(f"--workers {workers}: must be at least 1")
    stage, frame_list = frames_of(stage_path, frames, prims)
    output = Path(output).expanduser().absolute()
    shot = io.open_stage(layer_onto) if layer_onto is not None else None
    planned = check_publish_paths(
        output, versions=True, inputs=[stage, shot],
        extra={"--stats file": stats,
               "--layer-onto root": None if shot is None else layered_root_path(output, layer_onto)},
        files=("--stats file",))
    stats, layered = planned.get("--stats file"), planned.get("--layer-onto root")
    ranges = chunk_ranges(frame_list, chunk_size)
    paths.check_name(chunk_path(output.parent, output, *ranges[-1]), "chunk layer")
    stage_path = str(Path(stage_path).absolute())
    folder = new_version(output)
    bar = Progress(len(frame_list), f"resolving {len(ranges)} chunk(s)", progress)
    cluster, client, published, results = None, None, False, []
    try:
        if scheduler is None:
            workers = min(2 if workers is None else workers, len(ranges))
            try:
                cluster = local_cluster(workers)
            except RuntimeError as exc:
                raise UsdHairError(f"--workers {workers}: the local Dask cluster did not start ({exc})") from None
            client = distributed.Client(cluster)
        else:
            client = connect(distributed, scheduler)
        futures = {client.submit(_chunk_task, stage_path, str(chunk_path(folder, output, a, b)), a, b,
                                 list(prims), debug_primvars, motion, retries=retries, pure=False): (a, b)
                   for a, b in ranges}

        def finished(result, a, b):
            results.append(result)
            bar.update(sum(r["frames"][1] - r["frames"][0] + 1 for r in results))
        _gather(distributed, client, futures, retries, finished)
        results.sort(key=lambda r: r["frames"][0])
        before = {v for v, sets in published_versions(chunk_folder_of(output)).items() if output in sets}
        stitched = stitch(output, [r["chunk"] for r in results], (frame_list[0], frame_list[-1]))
        published = True
    finally:
        bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        if not published:  # nothing refers to this version: drop it (and the chunks that did finish)
            drop_version(folder)
    prune_versions(output, keep=before)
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
    output = Path(output).expanduser().absolute()
    check_publish_paths(output, versions=True, inputs=[stage])
    stage_path = str(Path(stage_path).absolute())
    ranges = chunk_ranges(frame_list, chunk_size)
    paths.check_name(chunk_path(output.parent, output, *ranges[-1]), "chunk layer")
    folder = new_version(output, "planned")
    prog, prim_args = _program(), [a for p in prims for a in ("--prim", p)]
    chunks = []
    for a, b in ranges:
        path = str(chunk_path(folder, output, a, b))
        chunks.append({"frames": [a, b], "output": path,
                       "argv": [*prog, "resolve", stage_path, f"--frames={a}-{b}", "-o", path, *prim_args,
                                *motion.argv()]})
    stitch_argv = [*prog, "stitch", str(output), *(c["output"] for c in chunks),
                   f"--frames={frame_list[0]}-{frame_list[-1]}"]
    return {"output": str(output), "folder": str(folder), "frames": [frame_list[0], frame_list[-1]],
            "chunk_size": chunk_size, "chunks": chunks, "stitch": {"argv": stitch_argv}}


def shell_lines(planned):
    """The plan as shell lines: the chunks' resolves, then the stitch."""
    return [shlex.join(c["argv"]) for c in planned["chunks"]] + [shlex.join(planned["stitch"]["argv"])]
