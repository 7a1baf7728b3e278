"""Files of a tuning run: atomic writes, strict JSON, a folder lock, checkpoints that cannot run code.

A killed run never leaves a half-written file (every write goes to a unique
temporary name in the same folder and is renamed into place); a second run on
a folder in use is refused (a lock holding the owner's pid, taken over when
that process no longer exists, so a killed run does not leave it stuck); a
checkpoint is an ``.npz`` of plain arrays read with ``allow_pickle=False``,
with the run's state as JSON inside it, so a checkpoint from an untrusted
folder cannot execute anything, and a damaged one is reported as such.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import math
import os
import signal
import tempfile
import threading
from typing import Optional

import numpy as np

TMP_PREFIX = ".tmp-"
LOCK = ".lock"
CHECKPOINT_FORMAT = 1


_PENDING: list = []  # a Ctrl-C that interrupt() saw; raised again by raise_if_interrupted()


def interrupt(signum=None, frame=None):
    """A SIGINT handler that raises KeyboardInterrupt and remembers it.  Python drops an exception raised inside
    a garbage-collector callback (JAX's ``_xla_gc_callback`` is one): without the memory such a Ctrl-C would be
    lost and the run would go on to the end."""
    _PENDING.append(True)
    raise KeyboardInterrupt


def forget_interrupt() -> None:
    """Forget a Ctrl-C that :func:`interrupt` saw (one left by an earlier run in this process)."""
    _PENDING.clear()


def raise_if_interrupted() -> None:
    """Raise the Ctrl-C that :func:`interrupt` saw, where it was dropped on the way (see there)."""
    if _PENDING:
        _PENDING.clear()
        raise KeyboardInterrupt


@contextlib.contextmanager
def ctrl_c_held():
    """Hold a Ctrl-C (SIGINT) until the block ends, then raise it: an interrupt cannot land between creating a
    temporary file and renaming or removing it.  Outside the main thread signals go elsewhere: nothing to hold."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        yield  # (None: a handler not installed from Python, which cannot be put back)
        return
    seen = []
    previous = signal.signal(signal.SIGINT, lambda *_: seen.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if seen:
            if callable(previous):
                previous(signal.SIGINT, None)  # Python's own handler raises KeyboardInterrupt
            elif previous == signal.SIG_DFL:
                raise KeyboardInterrupt


def write_atomic(path: str, data: bytes) -> None:
    raise_if_interrupted()
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with ctrl_c_held():
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX, suffix=os.path.basename(path))
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def strict(obj):
    """``obj`` with every non-finite float written as the string "inf", "-inf" or "nan" (strict JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def write_json(path: str, obj) -> None:
    """Strict JSON (RFC 8259): unbounded values such as an infinite limit are the string "inf"."""
    write_atomic(path, (json.dumps(strict(obj), indent=2, allow_nan=False) + "\n").encode())


def write_text(path: str, text: str) -> None:
    write_atomic(path, text.encode())


def write_figure(fig, path: str, dpi: int = 120) -> None:
    """Render a matplotlib figure in memory and write it atomically as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    write_atomic(path, buf.getvalue())


# Each tool's own record in its output folder (the file that says the folder is that tool's output)
RECORDS = {"python -m tuning.optimize": "result.json", "python -m tuning.identify": "identified.json",
           "python -m tuning.identify --design": "excitation.json"}


def check_folder_owner(path: str, tool: str, force: Optional[bool] = False) -> None:
    """Refuse ``path`` where it holds another tool's output (its record, RECORDS): writing there would replace
    that run's files (a tuning run's config.toml, say).  ``force``: write anyway (None: the tool has no --force).
    A folder holding ``tool``'s own earlier output is that output's to replace."""
    if force or not os.path.isdir(path):
        return
    for other, record in RECORDS.items():
        if other != tool and os.path.exists(os.path.join(path, record)):
            raise ValueError(f"out: {path!r} holds the output of {other} ({record}), whose files this run would "
                             "replace: choose another folder" + ("" if force is None else ", or pass --force"))


def check_output_file(path: str, inputs, ours, force: bool = False) -> None:
    """Before anything is computed: ``path`` can take the file, is none of ``inputs``, and is absent, or is this
    tool's own earlier output (``ours(text)`` true of its first 4 kB), or ``force``."""
    real = os.path.realpath(path)
    for src in inputs:
        if os.path.exists(src) and os.path.realpath(src) == real:
            raise ValueError(f"out: {path!r} is the input {src!r}; writing it would replace the input: choose "
                             "another file")
    if os.path.isdir(path):
        raise ValueError(f"out: {path!r} is a folder; give a file name")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        below = next((f for f in _parents(folder) if os.path.exists(f)), None)
        if below is not None and not os.path.isdir(below):
            raise ValueError(f"out: {path!r} lies below {below!r}, which is a file, not a folder")
    else:  # a file made and removed there, as the write will (a permission bit, a read-only filesystem, a quota)
        _probe(folder)
    if os.path.exists(path) and not force:
        try:
            with open(path, "rb") as f:
                head = f.read(4096).decode("utf-8", "replace")
        except OSError as exc:
            raise ValueError(f"out: {path!r} cannot be read ({exc.strerror or exc})") from None
        if not ours(head):
            raise ValueError(f"out: {path!r} exists and is not this tool's earlier output; choose another file, "
                             "or pass --force to replace it")


def _parents(folder: str):
    while True:
        yield folder
        up = os.path.dirname(folder)
        if up == folder:
            return
        folder = up


def prepare_folder(path: str, tool: str = "", force: Optional[bool] = False) -> bool:
    """Create ``path`` if needed and check it can be written, before anything is computed.  Returns the folders it
    made, deepest first (empty where ``path`` existed), for :func:`discard_folder` when the run fails before
    writing into them.  ``tool``: the writer, which may not write into another tool's output
    (:func:`check_folder_owner`) unless ``force``."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"out: {path!r} exists and is not a folder")
    if tool:
        check_folder_owner(path, tool, force)
    made = [f for f in _parents(os.path.abspath(path)) if not os.path.exists(f)]  # what makedirs will make
    try:
        try:
            os.makedirs(path, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"out: cannot write to folder {path!r}: {exc.strerror or exc}") from None
        _probe(path)
    except ValueError:
        discard_folder(made)  # none left behind
        raise
    return made


def _probe(folder: str) -> None:
    """Raise ValueError, naming ``folder``, unless a file can be made in it (made and removed at once; never left
    behind by a Ctrl-C)."""
    try:
        with ctrl_c_held():
            fd, probe = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX, suffix="probe")
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"out: cannot write to folder {folder!r}: {exc.strerror or exc}") from None


def discard_folder(made) -> None:
    """Remove the folders :func:`prepare_folder` made (``made``, deepest first) where nothing has been written into
    them since: only empty folders go."""
    for folder in made:
        try:
            os.rmdir(folder)
        except OSError:
            return


def remove_leftovers(path: str) -> list:
    """Delete temporary files a killed run left in ``path``; returns their names."""
    gone = []
    for p in glob.glob(os.path.join(glob.escape(path), TMP_PREFIX + "*")):
        try:
            os.unlink(p)
            gone.append(os.path.basename(p))
        except OSError:
            pass
    return gone


_held: dict = {}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FolderLock:
    """Exclusive use of a run folder by this process (re-entrant within it).

    The lock file holds the owner's pid; a lock whose process is gone (a
    killed run) is taken over.
    """

    def __init__(self, folder: str):
        self.path = os.path.join(os.path.abspath(folder), LOCK)

    def __enter__(self):
        if self.path in _held:
            _held[self.path] += 1
            return self
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    with open(self.path) as f:
                        pid = int(f.read().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    raise ValueError(f"out: {os.path.dirname(self.path)!r} is in use by another run (pid {pid}); "
                                     "wait for it to finish or choose another --out") from None
                try:
                    os.unlink(self.path)  # stale: its run was killed
                except FileNotFoundError:
                    pass
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            _held[self.path] = 1
            return self
        raise ValueError(f"out: could not take the lock {self.path!r}")

    def __exit__(self, *exc):
        _held[self.path] -= 1
        if not _held[self.path]:
            del _held[self.path]
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
        return False


def config_hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(strict(key), sort_keys=True).encode()).hexdigest()


def write_checkpoint(path: str, meta: dict, arrays: dict) -> None:
    """One ``.npz``: the arrays, and ``meta`` (with the format version) as UTF-8 JSON."""
    meta = {"format": CHECKPOINT_FORMAT, **meta}
    blob = np.frombuffer(json.dumps(strict(meta), allow_nan=False).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, __meta__=blob, **{k: np.asarray(v) for k, v in arrays.items()})
    write_atomic(path, buf.getvalue())


def read_checkpoint(path: str) -> tuple[dict, dict]:
    """(meta, arrays) of a checkpoint; ValueError naming the file and pointing at --fresh if it is damaged."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays.pop("__meta__").tobytes().decode())
        if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"unknown checkpoint format {meta.get('format') if isinstance(meta, dict) else meta!r}")
    except Exception as exc:  # truncated, empty, garbage, a pickle, another format
        reason = str(exc) or type(exc).__name__
        raise ValueError(f"out: the checkpoint {path!r} is damaged or not a checkpoint of this version ({reason}); "
                         "rerun with --fresh to start over") from None
    return meta, arrays
