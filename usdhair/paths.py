"""Every path a run writes, checked before any work starts; temporary files that never
outlive the process; USD and OS errors as one-line UsdHairErrors.

- `plan_outputs(inputs, {role: path})` is the one check of the paths a run will write
  (DESIGN.md "The output layer"): call it right after opening the inputs, before any frame.
- `temp_beside(path)` names and registers a temporary file; `discard(temp)` removes it.
  Registered files still on disk are removed at interpreter exit, and `raise_on_termination()`
  turns SIGTERM/SIGHUP into an exception so that every `with` block cleans up on the way out.
- `usd_errors(path, doing)` is the one place a Tf.ErrorException or OSError becomes a
  UsdHairError: one line naming the file and what is wrong.

This module does not import pxr at import time (the CLI imports it before anything heavy).
"""

import atexit
import errno
import os
import re
import signal
import threading
from contextlib import contextmanager
from pathlib import Path

from .errors import UsdHairError

LAYER_EXTENSIONS = (".usdc", ".usda", ".usd")  # the USD formats Sdf writes in place
VERSION_FOLDER = re.compile(r"^v(\d{3,})$")  # farm's OUT.chunks/vNNN/


# --------------------------------------------------------------------------- planning outputs

def _real(path):
    return Path(os.path.realpath(path))


def _same_file(a, b):
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def input_files(inputs):
    """{real path: label} of every file the run reads: each Usd.Stage's used layers (sublayers,
    references, payloads), Sdf.Layers, or plain paths. None entries are skipped."""
    found = {}
    for item in inputs:
        if item is None:
            continue
        if hasattr(item, "GetUsedLayers"):
            layers = item.GetUsedLayers()
        elif hasattr(item, "realPath"):
            layers = [item]
        else:
            found.setdefault(_real(item), str(item))
            continue
        for layer in layers:
            if layer.realPath:
                found.setdefault(_real(layer.realPath), layer.identifier)
            for clip in clip_files(layer):  # value clips (and their manifest) the stage reads lazily
                found.setdefault(_real(clip), f"a value clip of {layer.identifier}")
    return found


def clip_files(layer, anchor=None):
    """The files the value clips authored in `layer` read: every clip asset path and manifest,
    resolved against the layer (Usd opens clip layers only when a time needs them, so a stage's
    used layers do not list them), or against the file `anchor` (for an anonymous copy of it)."""
    if not layer.realPath and anchor is None:
        return []
    from pxr import Sdf

    found = []

    def visit(path):
        if not path.IsPrimPath():
            return
        clips = layer.GetPrimAtPath(path).GetInfo("clips") if layer.GetPrimAtPath(path).HasInfo("clips") else None
        for clip_set in dict(clips or {}).values():
            assets = list(clip_set.get("assetPaths", [])) + [clip_set.get("manifestAssetPath")]
            for asset in assets:
                if asset is not None and asset.path:
                    found.append(Sdf.ComputeAssetPathRelativeToLayer(layer, asset.path) if anchor is None
                                 else os.path.join(Path(anchor).absolute().parent, asset.path))
    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return found


def _check_layer_extension(path, role):
    suffix = path.suffix.lower()
    if suffix == ".usdz":
        raise UsdHairError(f"{path}: the {role} cannot be .usdz (a usdz package is not writable in place); "
                           "write .usdc and package it afterwards (usdzip)")
    if suffix not in LAYER_EXTENSIONS:
        raise UsdHairError(f"{path}: the {role} needs a USD layer extension; use .usdc, .usda or .usd")


def _check_folder_writable(folder, path, role):
    if not folder.exists():
        raise UsdHairError(f"{path}: the folder of the {role}, {folder}, does not exist; create it first")
    if not folder.is_dir():
        raise UsdHairError(f"{path}: {folder} is a file, not a folder; give the {role} a path in a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsdHairError(f"{path}: the folder of the {role}, {folder}, is not writable")


def check_name(path, role):
    """A name the file system can hold (else the OS says ENAMETOOLONG only when it is written)."""
    try:
        limit = os.pathconf(path.parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    limit -= len(f"..{os.getpid()}.compact")  # its temporary name (temp_beside) is longer
    if len(os.fsencode(path.name)) > limit:
        raise UsdHairError(f"{str(path)[:60]}...: the {role}'s file name is {len(os.fsencode(path.name))} bytes long; "
                           f"give at most {limit} (the file system's limit, less room for a temporary name)")


def plan_outputs(inputs, outputs, files=(), folders=()):
    """Check every path a run will write before any work starts; nothing is written here.

    inputs: what the run reads: Usd.Stages (every layer they use counts), Sdf.Layers or paths.
    outputs: {role: path or None}; the role names the path in messages ("output layer",
    "--stats file", "--layer-onto root", ...). Roles in `files` are plain files (e.g. JSON),
    roles in `folders` are folders the run fills (created when missing); every other role
    is a USD layer: .usdc, .usda or .usd (.usdz is not writable in place).
    Each path must not be an input file (compared by resolved real path and by inode) nor
    another output of this run, must not be a folder (a folder role: must not be a file),
    its folder must exist and be writable, and an existing file must be writable.
    A file must not lie in a folder role's folder, nor be a published chunk (a file of a version
    folder that a published clip set points into, farm.published_chunk).
    Returns {role: absolute Path} (None roles left out). Raises UsdHairError on the first bad path.
    """
    read = input_files(inputs)
    planned, reals = {}, {}
    for role, given in outputs.items():
        if given is None:
            continue
        if str(given) == "":
            raise UsdHairError(f"the {role} is an empty path; give a file name")
        path = Path(given).expanduser().absolute()
        check_name(path, role)
        real = _real(path)
        if role in folders:
            if path.exists() and not path.is_dir():
                raise UsdHairError(f"{path}: the {role} is a file; give a folder")
            if path.is_dir():
                _check_folder_writable(path, path, role)
            else:
                _check_folder_writable(path.parent, path, role)
        else:
            if path.is_dir():
                raise UsdHairError(f"{path}: the {role} is a folder; give a file name (e.g. {path / 'hair.usdc'})"
                                   if role not in files else f"{path}: the {role} is a folder; give a file name")
            if role not in files:
                _check_layer_extension(path, role)
            for source, label in read.items():
                if real == source or _same_file(path, source):
                    which = "" if label in (str(path), str(real)) else f" ({label})"
                    raise UsdHairError(f"{path}: the {role} is a layer of the input stage{which}; "
                                       f"write the {role} to a new file")
            _check_folder_writable(path.parent, path, role)
            if path.exists() and not os.access(path, os.W_OK):
                raise UsdHairError(f"{path}: the {role} exists and is not writable; make it writable or "
                                   "write to a new file")
            if role not in files and VERSION_FOLDER.match(path.parent.name) and path.parent.parent.name.endswith(
                    ".chunks"):
                from .farm import published_chunk  # pxr and more: only for a path in a version folder

                published = published_chunk(path)
                if published is not None:
                    raise UsdHairError(f"{path}: the {role} is a chunk of the published clip set {published}; "
                                       "write a new version (plan again) instead")
        for other, other_real in reals.items():
            if other_real == real:
                raise UsdHairError(f"{path}: the {role} is also the {other} of this run; give each its own path")
            for inner, folder, outer in ((path, planned[other], other), (planned[other], path, role)):
                if outer in folders and inner != folder and folder in inner.parents:
                    raise UsdHairError(f"{inner}: lies in the {outer} of this run ({folder}); write it elsewhere")
        planned[role], reals[role] = path, real
    return planned


# --------------------------------------------------------------------------- temporary files

_LIVE = set()  # temporary files of this process that are still on disk
_LOCK = threading.Lock()


def temp_beside(path, tag="tmp"):
    """A registered temporary file beside `path` (`.NAME.PID.TAGEXT`, same extension, so the
    same format): removed by `discard`, or at interpreter exit if still there."""
    path = Path(path)
    temp = path.parent / f".{path.stem}.{os.getpid()}.{tag}{path.suffix}"
    track(temp)
    return temp


def track(temp):
    """Register a temporary file named elsewhere (removed by `discard`, or at exit)."""
    with _LOCK:
        _LIVE.add(Path(temp))


def discard(temp):
    """Remove a temporary file from temp_beside (missing is fine) and forget it."""
    try:
        os.unlink(temp)
    except OSError:  # missing (fine), or a name the OS refuses (then it was never created)
        pass
    finally:
        with _LOCK:
            _LIVE.discard(Path(temp))


def release(temp):
    """Forget a temporary file that was renamed into place (so it is not removed at exit)."""
    with _LOCK:
        _LIVE.discard(Path(temp))


@atexit.register
def remove_live_temps():
    """Remove every registered temporary file still on disk (runs at interpreter exit)."""
    with _LOCK:
        live = list(_LIVE)
    for temp in live:
        try:
            discard(temp)
        except OSError:
            pass


def write_text(path, text, untouched="file"):
    """Write `text` to `path` atomically: into a registered temporary file, renamed into place."""
    path = Path(path)
    temp = temp_beside(path)
    try:
        with usd_errors(path, "writing", untouched):
            temp.write_text(text)
            os.replace(temp, path)
        release(temp)
    finally:
        discard(temp)


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived: raised from the signal handler so that `with` blocks clean up."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum
        self.name = signal.Signals(signum).name


TERMINATING = (signal.SIGTERM, signal.SIGHUP)


def raise_on_termination():
    """From now on SIGTERM and SIGHUP raise Terminated (once: a second signal is ignored so the
    cleanup is not cut short). Returns a function restoring the previous handlers. Only in the
    main thread; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        for s in TERMINATING:
            signal.signal(s, signal.SIG_IGN)
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in TERMINATING}

    def restore():
        for s, h in previous.items():
            signal.signal(s, h)
    return restore


# --------------------------------------------------------------------------- USD and OS errors

_TF_MESSAGE = re.compile(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*$", re.S | re.M)
_FULL = {errno.ENOSPC: ("disk full", "free space"), errno.EDQUOT: ("disk quota exceeded", "free space"),
         errno.EFBIG: ("file size limit reached", "raise the limit (ulimit -f)")}
_FULL_TEXT = {os.strerror(e): what for e, what in _FULL.items()}
FULL_DISK, FULL_SIZE_LIMIT = _FULL[errno.ENOSPC], _FULL[errno.EFBIG]


def full_in_text(text):
    """(what, advice) when an error text (USD's, OpenImageIO's) says the disk or a size limit is full."""
    for known, what in _FULL_TEXT.items():
        if known in (text or ""):
            return what
    return None


def tf_messages(exc):
    """The messages of a Tf.ErrorException, without the C++ function/file/line noise, in order, once each."""
    text = str(exc)
    found = [m.strip() for m in _TF_MESSAGE.findall(text)] or [line.strip() for line in text.splitlines()
                                                                if line.strip()]
    return list(dict.fromkeys(found))


def _is_tf_error(exc):
    return type(exc).__name__ == "ErrorException" and type(exc).__module__.startswith("pxr")


def describe(exc):
    """(kind, text) of an OSError or Tf.ErrorException: kind is (what, advice) when the disk or a
    size limit is full, else None."""
    if isinstance(exc, OSError):
        return _FULL.get(exc.errno), exc.strerror or str(exc)
    messages = tf_messages(exc)
    for m in messages:
        if full_in_text(m) is not None:
            return full_in_text(m), m
    return None, messages[0] if messages else type(exc).__name__


def one_line(exc):
    """The one line for an OSError or Tf.ErrorException that reached the CLI unnamed, else None."""
    if not (isinstance(exc, OSError) or _is_tf_error(exc)):
        return None
    kind, text = describe(exc)
    where = getattr(exc, "filename", None)
    where = f"{where}: " if where else ""
    return f"{kind[0]}: {where}{kind[1]} and run again" if kind is not None else f"{where}{text}"


@contextmanager
def usd_errors(path, doing, untouched=None):
    """Turn a Tf.ErrorException or OSError inside the block into one UsdHairError line naming
    `path` and what went wrong while `doing` (e.g. "saving the output layer"). untouched: a file
    the failure left as it was (said in the message), e.g. the previous output."""
    try:
        yield
    except UsdHairError:
        raise
    except Exception as exc:
        if not (isinstance(exc, OSError) or _is_tf_error(exc)):
            raise
        kind, text = describe(exc)
        tail = f" (the previous {untouched} is untouched)" if untouched else ""
        if kind is not None:
            raise UsdHairError(f"{kind[0]}: {doing} {path} failed; {kind[1]} and run again{tail}") from None
        raise UsdHairError(f"{path}: {doing} failed: {text}{tail}") from None
