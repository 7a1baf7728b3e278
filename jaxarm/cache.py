"""JAX's persistent compilation cache, for the command-line tools and the experiments.

A second run of the same problem loads its compiled programs from disk instead of
compiling them again.  :func:`enable` points JAX's own cache
(``jax_compilation_cache_dir``) at a folder under the user's cache directory
(``$XDG_CACHE_HOME/jaxarm/xla``, else ``~/.cache/jaxarm/xla``), with every program
admitted whatever its compile time.  The environment variable ``JAXARM_CACHE``
chooses: ``0`` (or ``off``) leaves the cache off, a path puts it there.

Entries are keyed by JAX on the program, the jaxlib version, the XLA flags and the
devices, so processes with different settings never load each other's programs.
Several processes may share the folder: an entry is written once by whoever
compiles it first, and a reader that meets an entry still being written gets a
warning from JAX and compiles the program itself (tested in ``tests/test_cache.py``).
Tracing and lowering to HLO are never cached; only XLA's compilation is.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import jax

ENV = "JAXARM_CACHE"
OFF = ("0", "off", "false", "no")
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # one per program compiled or loaded from the cache
HIT_EVENT = "/jax/compilation_cache/cache_hits"  # one per program loaded from the persistent cache


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/jaxarm/xla``, or ``~/.cache/jaxarm/xla``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxarm" / "xla"


def enable(path: Optional[str] = None) -> Optional[str]:
    """Turn JAX's persistent compilation cache on; returns its folder, or None when it stays off.

    ``path`` None: ``$JAXARM_CACHE`` if set (``0``/``off``: stay off), else :func:`default_dir`.
    An explicit ``path`` wins over the environment; ``path="off"`` leaves it off.  A folder
    that cannot be created leaves the cache off with a warning: a run never fails for it.
    A cache directory the user already gave JAX (``JAX_COMPILATION_CACHE_DIR``) is kept.
    """
    choice = path if path is not None else os.environ.get(ENV, "")
    if str(choice).strip().lower() in OFF:
        return None
    if path is None and not choice and jax.config.jax_compilation_cache_dir:
        folder = Path(jax.config.jax_compilation_cache_dir)
    else:
        folder = Path(choice) if choice else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        import warnings

        warnings.warn(f"jaxarm: compilation cache off: cannot create {folder} ({exc})", stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    # every program, however quickly it compiled: a run is made of many small ones
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(folder)


class CompileCounter:
    """Counts XLA backend compilations, and programs loaded from the persistent cache, while open.

    ``with CompileCounter() as c: ...`` then ``c.compiled``, ``c.loaded``.  Listeners are
    registered once per process and count only while a counter is open (counters may nest).
    """

    _open: list = []
    _registered = False

    def __init__(self):
        self.requests = 0  # programs compiled or loaded
        self.loaded = 0

    @property
    def compiled(self) -> int:
        """Programs XLA compiled (those not loaded from the persistent cache)."""
        return self.requests - self.loaded

    @classmethod
    def _register(cls):
        if cls._registered:
            return

        def duration(event, _secs, **_):
            if event == COMPILE_EVENT:
                for c in cls._open:
                    c.requests += 1

        def event(name, **_):
            if name == HIT_EVENT:
                for c in cls._open:
                    c.loaded += 1

        jax.monitoring.register_event_duration_secs_listener(duration)
        jax.monitoring.register_event_listener(event)
        cls._registered = True

    def __enter__(self):
        self._register()
        CompileCounter._open.append(self)
        return self

    def __exit__(self, *exc):
        CompileCounter._open.remove(self)
        return False


# XLA keeps every compiled CPU program mapped in memory, a few memory maps each, for as long
# as a jit cache holds it.  A process that compiles thousands of programs (a test session, a
# long experiment) reaches the kernel's limit on maps per process (vm.max_map_count, 65530
# by default), and XLA then dies with SIGSEGV or SIGABRT on its next allocation, typically
# inside the persistent cache's ``executable.serialize()``.
MAP_LIMIT_FILE = "/proc/sys/vm/max_map_count"


def memory_maps() -> Optional[tuple]:
    """(maps this process holds, the kernel's limit), or None where ``/proc`` does not say."""
    try:
        with open("/proc/self/maps", "rb") as f:
            held = sum(1 for _ in f)
        with open(MAP_LIMIT_FILE) as f:
            limit = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return held, limit


def release_if_crowded(share: float = 0.5, maps: Optional[tuple] = None) -> bool:
    """Drop JAX's in-memory program caches (``jax.clear_caches``) once this process holds more
    than ``share`` of its memory-map limit; True when it did.

    Programs compiled later are compiled again, or loaded from the persistent cache.  ``maps``:
    a (held, limit) pair to judge instead of this process's own (:func:`memory_maps`).
    """
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must be in (0, 1), got {share!r}")
    maps = memory_maps() if maps is None else maps
    if maps is None or maps[0] <= share * maps[1]:
        return False
    import gc

    jax.clear_caches()
    gc.collect()
    return True
