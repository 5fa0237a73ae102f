"""How every control-path kernel is compiled: ``@kernel`` is numba's ``njit`` with our options.

* ``cache=True``: machine code is written to ``__pycache__`` beside the source (or under
  ``NUMBA_CACHE_DIR`` when that is set: numba's cache locator decides) and reused by later
  processes, so only the first run after an install (or a change) compiles.
  :func:`watching_compiles` tells when numba compiles (its documented "numba:compile"
  events: a kernel loaded from the cache fires none); what the harness says about it is
  ``emulator.compiles``. Processes that start together on a cold cache compile each big
  kernel once: the holders of the tick loops call them first under :func:`compile_lock`.
* ``nogil=True``: a kernel releases the GIL while it runs, so the remote-bus server threads
  and a host client in the same process keep running during a long batch of ticks.
* ``error_model="numpy"``: integer division by zero does not raise inside a kernel (every
  divisor in the firmware is a validated non-zero constant; this keeps the generated code
  free of Python exception checks).
* no runtime (numba's ``_nrt=False``): a kernel cannot allocate, as the MCU's loop does not;
  every array is allocated by the component that owns it, at set-up. Without the runtime no
  reference counting runs on every array access either, which is several times faster.
* ``@inlined`` (below) for the steps called from one place, and for small helpers called
  with constants: numba inlines them into their caller before typing it, so they are
  compiled as part of the caller, not on their own (compile time), and a constant argument
  does not make numba compile a version of them per value.
* ``forceinline=True``: every kernel is marked always-inline for LLVM, so a step called from
  the tick is compiled into it instead of being called (a call passes every array of the
  records it is given on the stack; inlined, the same bits, several times faster).

A kernel's state arguments are records (``firmware.memory``): numba types a structured
array from its dtype on its fast path, so a tick loop called from Python with a dozen
records dispatches without any help from numba's internals.

Setting ``NUMBA_DISABLE_JIT=1`` in the environment before Python starts makes every kernel
a plain Python function, for a debugger: on the firmware's int64 and float64 state it gives
the same bits (tests/test_event_loop.py). Called by hand with narrow numpy scalars (int8,
uint16) the plain functions compute in that width, where compiled ones widen to int64.

No float fast-math: the board and plant kernels keep IEEE semantics and the order of every
float operation, so their results do not depend on the compiler's choices.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numba
import numba.core.event

try:
    import fcntl
except ImportError:  # not POSIX: every process compiles for itself
    fcntl = None  # type: ignore[assignment]

F = TypeVar("F", bound=Callable[..., Any])

#: True when NUMBA_DISABLE_JIT is set: kernels run as plain Python.
JIT_DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")


def _numpy_support_without_scipy() -> None:
    """Load numba's numpy function library without importing scipy.linalg (a large share of
    the start of every process that loads a kernel: each ``sandbot`` command, each emulator,
    each test worker; docs/performance.md).

    The one place the project reaches into numba: ``numba.np.linalg.ensure_blas`` is
    replaced while ``numba.np.arraymath`` is imported, and put back.
    tests/test_jit.py::test_loading_kernels_does_not_import_scipy_and_np_dot_still_compiles
    fails the day a numba release moves it (scipy.linalg is imported again).

    When numba first loads or compiles a kernel it imports ``numba.np.arraymath``, which
    imports ``scipy.linalg`` only to learn whether a BLAS is there for the inner product of
    ``np.correlate``/``np.convolve`` in kernels (our kernels use neither; without it numba
    uses a plain loop for them, whose float sums may differ in the last bits). ``np.dot``
    and ``np.linalg`` in kernels are not affected: they look for the BLAS themselves, when
    compiled.
    """
    try:
        import numba.np.linalg as linalg
    except ImportError:  # another numba layout: leave it to numba
        return
    look_for_blas = getattr(linalg, "ensure_blas", None)
    if look_for_blas is None or "numba.np.arraymath" in sys.modules:
        return

    def not_looked_for() -> None:
        raise ImportError("BLAS not looked for (firmware.jit)")

    linalg.ensure_blas = not_looked_for
    try:
        import numba.np.arraymath  # noqa: F401  (binds the stand-in at its import)
    finally:
        linalg.ensure_blas = look_for_blas


_numpy_support_without_scipy()


_OPTIONS: dict[str, Any] = {
    "cache": True,
    "nogil": True,
    "error_model": "numpy",
    "_nrt": False,
    "forceinline": True,
}


def kernel(fn: F) -> F:
    """Compile ``fn`` as a control-path kernel (see the module doc)."""
    return numba.njit(**_OPTIONS)(fn)


def called(fn: F) -> F:
    """Compile ``fn`` as a kernel its callers call instead of inlining (numba's IR or LLVM):
    for a large step run once per tick (the stroke classifier, the adaptive mode), where a
    call costs little against its own work and inlining it into every tick loop multiplies
    the compile time."""
    return numba.njit(**{**_OPTIONS, "forceinline": False})(fn)


def inlined(fn: F) -> F:
    """A kernel that numba inlines into its caller before compiling it (``inline="always"``):
    for the steps of the tick, each called from one place.

    Every kernel compiled on its own costs a full compile, and LLVM optimises its callees'
    code again in each caller that links them in; inlined, a step is compiled once, as part
    of the tick (a cold start's compile time: docs/performance.md). A constant argument
    (``enter_fault(f, r, F_ESTOP)``) is typed with its value only inside the caller, where a
    kernel of its own would be compiled again for each value. Called from Python it still
    works (numba compiles it then).
    """
    return numba.njit(inline="always", **_OPTIONS)(fn)


#: [s] longest a process waits for another's compile before compiling itself (a holder that
#: was stopped or hangs must not stop every other process's compiles)
COMPILE_LOCK_WAIT_S = 120.0
#: [s] between two tries of a held lock
_LOCK_POLL_S = 0.05
#: lock files this process holds now: a nested or concurrent use in this process does not
#: wait on itself (numba's own compiler lock orders the compiles of one process)
_HELD: set[str] = set()


def compile_lock_path() -> str:
    """The lock file of the kernels' on-disk cache: under ``NUMBA_CACHE_DIR`` when that is
    set, else in firmware/__pycache__ (numba's cache beside the sources)."""
    cache = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.path.dirname(__file__), "__pycache__"
    )
    return os.path.join(cache, "sandbot-compile.lock")


@contextlib.contextmanager
def compile_lock() -> Iterator[None]:
    """Hold the kernels' compile lock (an exclusive ``flock`` on :func:`compile_lock_path`)
    for the block: the first call of an entry kernel in a process runs under it (the tick
    loops, ``Firmware.tick``), so processes that start together on a cold cache (test
    workers on a fresh clone, ``sandbot demo`` and its children) compile each kernel once:
    the others wait, and numba then loads the machine code from the cache.

    A process never waits on a lock it holds itself, and waits at most
    ``COMPILE_LOCK_WAIT_S`` for another (a stopped or hung holder), then goes on without; a
    no-op where the file cannot be opened, there is no ``flock``, or without JIT. The kernel
    frees the lock if the holder dies."""
    path = compile_lock_path()
    if JIT_DISABLED or fcntl is None or path in _HELD:
        yield
        return
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield
        return
    try:
        deadline = time.monotonic() + COMPILE_LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    break  # compile here after all: the same machine code, written twice
                time.sleep(_LOCK_POLL_S)
            except OSError:  # no locks on this file system: compile without one
                break
        _HELD.add(path)
        try:
            yield
        finally:
            _HELD.discard(path)
    finally:
        os.close(fd)  # closing the descriptor releases the lock


@dataclass
class Compiles:
    """What this process compiled while watched (:func:`watching_compiles`): machine code
    numba built because it found none in the on-disk cache (a kernel loaded from the cache
    is not a compile)."""

    #: the kernels compiled ("module.name"), in the order their compiles started; nested
    #: ones (compiled for a kernel being compiled) included, numba's own helpers left out
    kernels: list[str] = field(default_factory=list)
    #: [s] wall time inside the outermost compiles (a nested compile is inside its caller's)
    seconds: float = 0.0
    #: the compiles under way now, outermost first ("" for numba's own helpers)
    compiling: list[str] = field(default_factory=list)
    #: [s] the clock's reading when the first compile started (None: none yet)
    first_at: float | None = None

    @property
    def any(self) -> bool:
        return bool(self.kernels)


#: called as a kernel's compile starts: (its "module.name", nesting depth (0: called from
#: Python), [s] since the first compile of the watch)
OnCompile = Callable[[str, int, float], object]


class _CompileListener(numba.core.event.Listener):
    """numba's "numba:compile" events (fired only when numba compiles, after a cache miss)
    into a :class:`Compiles`. Compiles run under numba's global compiler lock, so one
    thread at a time: the compiles under way are one stack."""

    def __init__(self, on_compile: OnCompile | None, clock: Callable[[], float]) -> None:
        self.compiles = Compiles()
        self._on_compile = on_compile
        self._clock = clock
        self._outer_t0 = 0.0

    def on_start(self, event: Any) -> None:
        now = self._clock()
        c = self.compiles
        depth = len(c.compiling)
        if depth == 0:
            self._outer_t0 = now
        if c.first_at is None:
            c.first_at = now
        fn = getattr(event.data.get("dispatcher"), "py_func", None) if event.data else None
        module = getattr(fn, "__module__", "") or ""
        if fn is None or module.split(".")[0] == "numba":
            c.compiling.append("")  # numba's own overloads (min, max, ...): not our kernels
            return
        name = f"{module}.{fn.__name__}"
        c.compiling.append(name)
        c.kernels.append(name)
        if self._on_compile is not None:
            self._on_compile(name, depth, now - c.first_at)

    def on_end(self, event: Any) -> None:
        c = self.compiles
        if c.compiling:
            c.compiling.pop()
        if not c.compiling:
            c.seconds += self._clock() - self._outer_t0


@contextlib.contextmanager
def watching_compiles(
    on_compile: OnCompile | None = None, clock: Callable[[], float] = time.perf_counter
) -> Iterator[Compiles]:
    """Within the block, count what this process compiles (every thread's compiles): the
    :class:`Compiles` yielded fills in as they happen. ``on_compile`` hears each kernel as
    its compile starts (see :data:`OnCompile`); ``clock`` [s] times them. Nothing is
    reported for kernels loaded from the on-disk cache, nor under NUMBA_DISABLE_JIT."""
    listener = _CompileListener(on_compile, clock)
    with numba.core.event.install_listener("numba:compile", listener):
        yield listener.compiles
