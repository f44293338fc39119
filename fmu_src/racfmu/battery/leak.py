"""The leak check: the heap allocated per instantiate/free cycle (glibc's mallinfo2)."""

from __future__ import annotations

import ctypes
import functools
import gc
import math
import os
import sys
from collections.abc import Callable

from racfmu.battery.instance import Context, Instance

#: The leak check: warm-up cycles, then windows of cycles (the growth per cycle is the
#: least of the windows': a loss recurs in every window, a cache or allocator pool that
#: fills up does not), and the growth allowed per cycle [bytes].
LEAK_WARMUP = 100
LEAK_WINDOWS = 4
LEAK_CYCLES = 250
LEAK_LIMIT_BYTES = 64
#: A steady loss: the heap grows by the same number of bytes in at least this share of
#: a window's cycles (one block lost per cycle, as a free that forgets the instance).
STEADY_SHARE = 0.9


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks",
                                                "hblkhd", "usmblks", "fsmblks", "uordblks",
                                                "fordblks", "keepcost")]


@functools.cache
def _mallinfo2() -> Callable[[], _MallInfo2] | None:
    fn = getattr(ctypes.CDLL(None), "mallinfo2", None)
    if fn is not None:
        fn.restype = _MallInfo2
    return fn


def heap_in_use() -> int | None:
    """Bytes the C allocator has handed out and not taken back (glibc's mallinfo2: small
    blocks in use plus mmapped blocks): an allocation counts whether or not its pages were
    ever touched. None where mallinfo2 does not exist. (The function is looked up once:
    a lookup per call would itself allocate.)
    """
    fn = _mallinfo2()
    if fn is None:
        return None
    m = fn()
    return int(m.uordblks + m.hblkhd)


def rss_bytes() -> int:
    """Resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def steady_step(deltas: list[int]) -> tuple[int, int] | None:
    """The heap's growth per cycle when it is one and the same positive number of bytes in
    at least :data:`STEADY_SHARE` of the cycles, with how many cycles grew by it (a block
    of that size lost each cycle); None for any other pattern.
    """
    grew = [d for d in deltas if d > 0]
    if not grew:
        return None
    step = max(set(grew), key=grew.count)
    n = grew.count(step)
    return (step, n) if n >= STEADY_SHARE * len(deltas) else None


def instance_cycle(ctx: Context, x: Instance) -> None:
    """One cycle of the leak check on the loaded binary of ``x``: instantiate, initialize,
    one step (in Model Exchange: the event iteration, continuous-time mode, the derivatives
    at t0 + h), terminate, free (not fmpy's freeInstance, which would also unload it).
    """
    x.instantiate()
    if ctx.me:
        x.me_init()
        x.set_time(ctx.t0 + ctx.h)
        x.get_dx()
    else:
        x.init()
        x.step(ctx.t0, ctx.h)
    x.terminate()
    x.f("FreeInstance")(x.c)
    x.c = None
    x.messages.clear()


def check_leak(ctx: Context) -> None:
    """Memory growth per instantiate/free cycle: the C allocator's own counters (bytes
    handed out and not taken back) and the resident set (which also sees Python's arenas
    and mapped memory), over :data:`LEAK_WINDOWS` windows of :data:`LEAK_CYCLES` cycles
    after :data:`LEAK_WARMUP`; the least window is the FMU's figure.

    The cycles run on one loaded binary (instantiate, initialize, one step, terminate,
    free), so that the figure is the FMU's own (reloading the library each time adds about
    2 KB per cycle of fmpy and loader overhead even for an FMU written in C). A heap that
    grows by the same bytes in nearly every cycle is named: one block lost per cycle.
    """
    x = Instance(ctx, "leak")

    def cycle() -> None:
        instance_cycle(ctx, x)

    for _ in range(LEAK_WARMUP):  # warm up caches and allocator pools
        cycle()
    windows = []
    for _ in range(LEAK_WINDOWS):
        deltas = [0] * LEAK_CYCLES  # (made before the count: a growing list is heap too)
        gc.collect()
        heap0, rss0, blocks0 = heap_in_use(), rss_bytes(), sys.getallocatedblocks()
        last = heap0
        for i in range(LEAK_CYCLES):
            cycle()
            now = heap_in_use()
            if now is not None and last is not None:
                deltas[i] = now - last
            last = now
        gc.collect()
        heap1, rss1, blocks1 = heap_in_use(), rss_bytes(), sys.getallocatedblocks()
        per_heap = None if heap0 is None or heap1 is None else (heap1 - heap0) / LEAK_CYCLES
        per_rss = (rss1 - rss0) / LEAK_CYCLES
        windows.append({"bytes": max(per_rss, per_heap if per_heap is not None else -math.inf),
                        "heap": per_heap, "rss": per_rss,
                        "blocks": (blocks1 - blocks0) / LEAK_CYCLES, "deltas": deltas})
    least = min(windows, key=lambda w: w["bytes"])
    per = least["bytes"]
    limit = float(os.environ.get("RACFMU_LEAK_LIMIT", LEAK_LIMIT_BYTES))
    steady = steady_step(least["deltas"])
    ctx.result.measured.update(
        cycles=LEAK_CYCLES, windows=LEAK_WINDOWS, warmup=LEAK_WARMUP,
        bytes_per_cycle_by_window=[w["bytes"] for w in windows],
        heap_bytes_per_cycle=least["heap"], rss_bytes_per_cycle=least["rss"],
        python_blocks_per_cycle=least["blocks"], limit_bytes_per_cycle=limit,
        steady_block_bytes=steady[0] if steady else None)
    if per > limit:
        heap = least["heap"]
        what = (f"one block of {steady[0]} bytes (malloc's size of it) is lost in every "
                f"cycle ({steady[1]} of {LEAK_CYCLES} cycles grew the heap by exactly that)"
                if steady else "the growth is not one block per cycle")
        ctx.error("instance", f"{per:.0f} bytes per instantiate/free cycle (the least of "
                  f"{LEAK_WINDOWS} windows of {LEAK_CYCLES} cycles: heap "
                  f"{heap if heap is None else round(heap)}, RSS {least['rss']:.0f}; limit "
                  f"{limit:g}): {what}: {ctx.fn('FreeInstance')} does not give back what "
                  "the instance took")


