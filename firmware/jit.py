"""How every control-path kernel is compiled: ``@kernel`` is numba's ``njit`` with our options.

* ``cache=True``: machine code is written to ``__pycache__`` beside the source and reused by
  later processes, so only the first run after an install (or a change) compiles.
* ``nogil=True``: a kernel releases the GIL while it runs, so the remote-bus server threads
  and a host client in the same process keep running during a long batch of ticks.
* ``error_model="numpy"``: integer division by zero does not raise inside a kernel (every
  divisor in the firmware is a validated non-zero constant; this keeps the generated code
  free of Python exception checks).
* no runtime (numba's ``_nrt=False``): a kernel cannot allocate, as the MCU's loop does not;
  every array is allocated by the component that owns it, at set-up. Without the runtime no
  reference counting runs on every array access either, which is ~10x faster here (a
  robot's firmware tick: 4.8 us with it, 0.5 us without).
* ``@inlined`` (below) for the steps called from one place: compiled as part of their
  caller, not on their own (compile time).
* ``forceinline=True``: every kernel is marked always-inline for LLVM, so a step called from
  the tick is compiled into it instead of being called. Without it LLVM keeps most steps as
  calls, and each call passes every array of the named state (a ``FirmwareState`` is ~190
  machine words) on the stack: the firmware tick of one robot took ~0.55 us that way and
  ~0.11 us inlined (``benchmarks/bench_firmware.py``), the same bits either way.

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
from typing import Any, TypeVar

import numba
import numpy as np
from numba.core import sigutils, types
from numba.core.compiler_lock import global_compiler_lock

try:
    import fcntl
except ImportError:  # not POSIX: every process compiles for itself
    fcntl = None  # type: ignore[assignment]

F = TypeVar("F", bound=Callable[..., Any])

#: True when NUMBA_DISABLE_JIT is set: kernels run as plain Python.
JIT_DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")


def _numpy_support_without_scipy() -> None:
    """Load numba's numpy function library without importing scipy.linalg (0.27 s of CPU in
    every process that loads a kernel, ~1/3 of its start: each ``sandbot`` command, each
    emulator, each test worker).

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


def _one_version_per_type(dispatcher: Any) -> Any:
    """Type kernel-to-kernel calls by the arguments' types, not their constant values.

    Called from another kernel with a constant (``enter_fault(f, r, F_ESTOP)``), numba
    compiles the callee again for each constant (``Literal[int](4)``): ``enter_fault`` was
    compiled 4 times, the CAN message packer 5 times, ~8 s of a cold start's ~32 s of
    compile CPU. The callees are inlined into their callers by LLVM, which propagates the
    constants there anyway, so one version per argument type gives the same machine code
    in the caller.
    """
    if JIT_DISABLED:
        return dispatcher
    by_value = dispatcher.get_call_template

    def get_call_template(args: tuple, kws: dict) -> Any:
        return by_value(
            tuple(types.unliteral(a) for a in args),
            {k: types.unliteral(v) for k, v in kws.items()},
        )

    dispatcher.get_call_template = get_call_template
    return dispatcher


#: [s] longest a process waits for another's compile of a kernel before compiling it itself
#: (a holder that was stopped or hangs must not stop every other process's compiles)
COMPILE_LOCK_WAIT_S = 120.0
#: [s] between two tries of a held lock
_LOCK_POLL_S = 0.05
#: lock files this process holds now (taken under numba's compiler lock, so one thread at a
#: time): a nested compile that needs the same file again does not wait on itself
_HELD: set[str] = set()


@contextlib.contextmanager
def _file_lock(path: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing), waiting at most
    ``COMPILE_LOCK_WAIT_S`` for another process to release it; a no-op where the file cannot
    be opened, there is no ``flock``, this process holds it already, or the wait ran out.
    The kernel frees the lock if the holder dies."""
    if fcntl is None or path in _HELD:
        yield
        return
    try:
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


def _compiled_once_across_processes(dispatcher: Any) -> Any:
    """Make processes that need the same kernel on a cold cache compile it once, not each.

    Each kernel's compile runs under a file lock beside its on-disk cache. A process that
    finds the lock held waits for it, and then numba loads the other process's machine code
    from the cache instead of compiling it again. That happens when a program and its child
    start together (``sandbot emulate`` and the CAN-side precompile, ``firmware.precompile``)
    or when test workers start on a fresh clone: each kernel was compiled once per worker
    before, ~40 s of CPU each on two cores.

    Locks are taken inside numba's in-process compiler lock, so one thread of a process
    holds them at a time, and always from caller to callee along the call graph, which has
    no cycles: two processes cannot wait on each other. A process never waits on a lock it
    holds itself (a nested compile of the same kernel), and waits at most
    ``COMPILE_LOCK_WAIT_S`` for another (a stopped or hung holder), then compiles itself.
    """
    if JIT_DISABLED:
        return dispatcher
    try:
        lock_path = dispatcher._cache._cache_file._index_path + ".lock"
    except AttributeError:  # no on-disk cache to share (a numba without one)
        return dispatcher
    compile_here = dispatcher.compile

    def compile(sig: Any) -> Any:
        with global_compiler_lock:
            args, _ = sigutils.normalize_signature(sig)
            if dispatcher.overloads.get(tuple(args)) is not None:
                return compile_here(sig)  # compiled in this process already: no lock
            with _file_lock(lock_path):
                return compile_here(sig)

    dispatcher.compile = compile
    return dispatcher


def kernel(fn: F) -> F:
    """Compile ``fn`` as a control-path kernel (see the module doc)."""
    return _compiled_once_across_processes(_one_version_per_type(numba.njit(**_OPTIONS)(fn)))


def inlined(fn: F) -> F:
    """A kernel that numba inlines into its caller before compiling it (``inline="always"``):
    for the steps of the tick, each called from one place.

    Every kernel compiled on its own costs a full compile, and LLVM optimises its callees'
    code again in each caller that links them in; inlined, a step is compiled once, as part
    of the tick. ``sandbot demo`` on a cold cache: ~45 s of compile CPU time with every step
    a kernel of its own, ~31 s with the steps inlined. Called from Python it still works
    (numba compiles it then).
    """
    return _compiled_once_across_processes(numba.njit(inline="always", **_OPTIONS)(fn))


class BoundKernel:
    """A kernel called again and again from Python with the same trailing arguments (an
    emulator's named state), straight to its machine code while those stay the same objects.

    On every call numba's dispatcher works out the type of each argument to pick the machine
    code. For the tick's named-state tuples (NamedTuples of arrays, ~190 arrays in all) that
    takes ~40 us in Python, where a tick itself takes ~1 us: at one kernel call per real-time
    tick it was a fifth of the emulator's CPU. ``state()`` returns the trailing arguments;
    while it returns the same objects as on the last dispatched call, their types cannot
    have changed, and the call goes to the entry point of the machine code the dispatcher
    chose then (~2 us). When any of them was replaced (a test swaps ``board.consts`` for a
    sagging supply), the call goes through the dispatcher again, which checks the types.

    The leading arguments (``head``) are passed on each call. The machine code converts them
    without checking (a float where an int was is truncated, an array of another rank is
    misread), so the call also goes through the dispatcher whenever their kinds differ
    from the last dispatched call's: the type of each, and for an array its dtype, rank,
    C order and writeability (:func:`_kinds`, ~1 us).
    """

    __slots__ = ("_dispatcher", "_state", "_bound")

    def __init__(self, dispatcher: Callable[..., Any], state: Callable[[], tuple]) -> None:
        self._dispatcher = dispatcher
        self._state = state
        #: (entry point, the state it was chosen for, the heads' kinds then): one attribute,
        #: replaced whole, so a thread never pairs one call's entry point with another's state
        self._bound: tuple[Callable[..., Any], tuple, tuple] | None = None

    def __call__(self, *head: Any) -> Any:
        tail = self._state()
        kinds = _kinds(head)
        bound = self._bound
        if bound is not None and len(tail) == len(bound[1]) and kinds == bound[2]:
            for now, then in zip(tail, bound[1], strict=True):
                if now is not then:
                    break
            else:
                return bound[0](*head, *tail)
        args = head + tail
        result = self._dispatcher(*args)
        if JIT_DISABLED:  # a plain Python function: nothing to skip
            self._bound = (self._dispatcher, tail, kinds)
        else:
            typeof = self._dispatcher.typeof_pyval  # type: ignore[attr-defined]
            sig = tuple(typeof(a) for a in args)
            entry = self._dispatcher.overloads[sig].entry_point  # type: ignore[attr-defined]
            self._bound = (entry, tail, kinds)
        return result


def _kinds(head: tuple) -> tuple:
    """What the machine code chosen for ``head`` assumes of it: each argument's type, and
    for an array its dtype, rank, C order and writeability."""
    return tuple(
        (h.dtype, h.ndim, h.flags.c_contiguous, h.flags.writeable)
        if isinstance(h, np.ndarray)
        else type(h)
        for h in head
    )


def is_cached(dispatcher: Any) -> bool:
    """True if ``dispatcher`` (a kernel) has machine code in its on-disk cache already."""
    try:
        index = dispatcher._cache._cache_file._index_path
    except AttributeError:  # not compiled by numba (NUMBA_DISABLE_JIT) or a new numba
        return True
    return bool(os.path.exists(index))


def announce_first_compile(dispatcher: Any, echo: Callable[[str], object]) -> None:
    """Say once, before the first call of ``dispatcher`` on a fresh install, that the
    firmware is being compiled (it takes tens of seconds, once: the code is then cached)."""
    if not JIT_DISABLED and not is_cached(dispatcher):
        from firmware import precompile

        precompile.start()  # the CAN side on the other core meanwhile
        echo("compiling the firmware kernels (first run only, ~20 s)...")
