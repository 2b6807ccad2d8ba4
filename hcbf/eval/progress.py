"""A tiny progress bar (stderr) and a spawn-based parallel map that stops cleanly on Ctrl-C."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any


class Progress:
    """``[#####.....] 12/60 label (eta 30 s)`` on stderr; one line per 10 % when not a TTY."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30) -> None:
        self.total = max(int(total), 0)
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.done = 0
        self.t0 = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1
        self._draw()

    def _line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        elapsed = time.monotonic() - self.t0
        eta = (elapsed / self.done * (self.total - self.done)) if self.done else float("nan")
        tail = f"eta {eta:.0f} s" if self.done and self.done < self.total else f"{elapsed:.1f} s"
        return f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} {self.label} ({tail})"

    def _draw(self, final: bool = False) -> None:
        if self.tty:
            self.stream.write("\r" + self._line() + ("\n" if final else ""))
            self.stream.flush()
            return
        decile = int(10 * self.done / self.total) if self.total else 10
        if decile != self._last_decile or final:
            self._last_decile = decile
            self.stream.write(self._line() + "\n")
            self.stream.flush()

    def update(self, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        self._draw(final=self.done >= self.total)

    def close(self) -> None:
        if self.done < self.total and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _worker_init() -> None:
    # Ctrl-C goes to the whole process group; only the parent reacts (it terminates the pool).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(item: tuple[Callable, int, Any]) -> tuple[int, Any]:
    fn, index, task = item
    return index, fn(task)


def parallel_map(fn: Callable[[Any], Any], tasks: Sequence[Any], jobs: int, label: str) -> list[Any]:
    """``[fn(t) for t in tasks]`` in task order, over ``jobs`` spawned processes, with progress.

    ``fn`` must be a module-level function (it is pickled by reference). The spawn start method
    is used, never fork (other parts of the project hold Zenoh sessions, which do not survive
    a fork). On Ctrl-C (or any error) the workers are terminated and the exception propagates:
    nothing has been written yet, so no half-written output can remain.
    """
    tasks = list(tasks)
    results: list[Any] = [None] * len(tasks)
    bar = Progress(len(tasks), label)
    try:
        jobs = max(1, min(int(jobs), len(tasks)))
        if jobs == 1:
            for i, task in enumerate(tasks):
                results[i] = fn(task)
                bar.update()
            return results
        ctx = multiprocessing.get_context("spawn")
        saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({k: "1" for k in saved})  # one BLAS thread per worker (inherited at spawn)
        try:
            pool = ctx.Pool(jobs, initializer=_worker_init)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        # Ctrl-C only sets a flag, checked between short waits for results, so KeyboardInterrupt
        # is raised here and never inside the pool's own waiting (its condition variable, which
        # its result thread also takes: interrupted there, terminate() can block). Seen before
        # this: `hcbf eval` not stopping within 30 s of SIGINT in 3 of 5 full test-suite runs,
        # never when the test ran alone; not reproduced since.
        interrupted = threading.Event()
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
        try:
            pending = pool.imap_unordered(_call, [(fn, i, t) for i, t in enumerate(tasks)], chunksize=1)
            for _ in range(len(tasks)):
                while True:
                    if interrupted.is_set():
                        raise KeyboardInterrupt
                    try:
                        index, value = pending.next(timeout=0.1)
                        break
                    except multiprocessing.TimeoutError:
                        continue
                results[index] = value
                bar.update()
            pool.close()
            pool.join()
        except BaseException:
            pool.terminate()
            pool.join()
            raise
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        return results
    finally:
        bar.close()
