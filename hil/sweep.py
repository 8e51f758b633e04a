"""Independent virtual-time runs, serially, in local worker processes or on a Dask cluster.

A *run* is a call ``fn(**task)`` of a module-level (picklable) function on plain data
(dicts, dataclasses, numbers) that returns a plain dict, e.g.
``hil.demo.run_line_move(bench_config=..., move=...)``. Each run builds its own bench, hence
its own plant and its own extracted FMU (``FmuPlant`` extracts per instance), inside the
process that executes it: nothing is shared between runs, so a run's numbers do not depend on
where or in which order it runs, and serial, local-process and Dask execution give
bit-identical results.

Modes (:func:`run_many`):

* ``"serial"``: in this process, in order;
* ``"processes"`` (default): a ``concurrent.futures.ProcessPoolExecutor`` of ``workers``
  processes (default: the number of CPUs) started with ``spawn`` (fresh interpreters: no
  inherited plant, FMU handle, thread or matplotlib state; as with any ``spawn`` pool, a
  script calling this must guard its top level with ``if __name__ == "__main__":``);
* ``"dask"``: ``dask.distributed.Client(address)`` for a scheduler address such as
  ``"tcp://host:8786"`` (or an existing ``Client``); every worker must have this package and
  its plant FMU available (the FMU is built from source into the worker's own cache on
  first use).

Failures: an exception inside a run is caught in the worker and reported as an outcome with
``ok = False``, the error message, the traceback's tail and the run's parameters. A worker process that dies (crash, kill)
breaks the local pool: the runs it took down are retried one by one in fresh single-worker
pools, so only the run that kills its worker is reported failed; on Dask the scheduler
reschedules lost tasks and reports a task that keeps killing workers (``KilledWorker``). The
other runs' results are kept.
Progress: ``progress(done, total, outcome)`` is called in this process after each run.

Parameter grids (:func:`grid_points`, :func:`load_grid`): a TOML file with a ``[grid]``
table of lists (the Cartesian product is run) and an optional ``[fixed]`` table of single
values; what the keys mean is up to the caller (see ``hil.study.run_grid``).
"""

from __future__ import annotations

import itertools
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TextIO

from hil.plain_data import plain
from controller.config_file import read_toml
from controller.errors import RunError, UserError
from hil.progress import Progress as ProgressDisplay

__all__ = ["MODES", "SweepError", "GridFileError", "run_many", "print_progress", "plain", "grid_points", "load_grid",
           "failed", "succeeded"]

MODES = ("serial", "processes", "dask")

Outcome = dict[str, Any]
Progress = Callable[[int, int, Outcome], None]


class SweepError(RunError):
    """The sweep itself could not run (bad mode, no Dask, unreachable scheduler, bad grid)."""


class GridFileError(UserError, SweepError):
    """A bad parameter grid (file or axes): a user mistake, and a :class:`SweepError`."""


# ---------------------------------------------------------------------------- one run
def _run_one(fn: Callable[..., Mapping[str, Any]], index: int, task: Mapping[str, Any]) -> Outcome:
    """Execute one run in whatever process this is; never raises for a run's own failure."""
    t0 = time.perf_counter()
    try:
        result = fn(**task)
    except Exception as exc:  # a failed run is data, not a crash of the sweep
        tail = traceback.format_exception(type(exc), exc, exc.__traceback__)[-3:]
        return {"index": index, "ok": False, "result": None,
                "error": f"{type(exc).__name__}: {exc}", "traceback": "".join(tail),
                "wall_s": time.perf_counter() - t0, "pid": os.getpid()}
    return {"index": index, "ok": True, "result": dict(result), "error": None, "traceback": None,
            "wall_s": time.perf_counter() - t0, "pid": os.getpid()}


def _lost(index: int, why: str) -> Outcome:
    return {"index": index, "ok": False, "result": None, "error": why, "traceback": None,
            "wall_s": 0.0, "pid": None}


# ---------------------------------------------------------------------------- executors
def _serial(fn, tasks, report) -> None:
    for i, task in enumerate(tasks):
        report(_run_one(fn, i, task))


def _pool_round(fn, tasks, indices: Sequence[int], n: int, report) -> list[int]:
    """Run ``indices`` in a fresh pool of ``n`` spawned workers; returns those lost to a dead
    worker (``BrokenProcessPool`` fails every run still in the pool, guilty or not)."""
    lost = []
    with ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_run_one, fn, i, tasks[i]): i for i in indices}
        for fut in as_completed(futures):
            try:
                out = fut.result()
            except BrokenProcessPool:
                lost.append(futures[fut])
                continue
            report(out)
    return sorted(lost)


def _processes(fn, tasks, report, workers: int | None) -> None:
    n = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    lost = _pool_round(fn, tasks, range(len(tasks)), n, report)
    # a worker died (crash, kill, out of memory): retry each affected run alone, so that only
    # the run that kills its worker is reported as failed
    for i in lost:
        if _pool_round(fn, tasks, [i], 1, report):
            report(_lost(i, "worker process died while running it (crash, kill or out of memory)"))


def _dask(fn, tasks, report, dask: Any) -> None:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise SweepError("Dask mode needs 'dask[distributed]' (pip install 'robot-hil[study]')") from None
    own = not isinstance(dask, Client)
    try:
        client = Client(dask, timeout="10s") if own else dask
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"cannot reach the Dask scheduler {dask!r}: {exc}") from None
    try:
        futures = [client.submit(_run_one, fn, i, task, pure=False) for i, task in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            try:
                out = fut.result()
            except Exception as exc:  # KilledWorker, lost connection
                out = _lost(index[fut.key], f"Dask task lost: {type(exc).__name__}: {exc}")
            report(out)
            fut.release()
    finally:
        if own:
            client.close()


# ---------------------------------------------------------------------------- the API
def run_many(fn: Callable[..., Mapping[str, Any]], tasks: Sequence[Mapping[str, Any]], *,
             mode: str = "processes", workers: int | None = None, dask: Any = None,
             progress: Progress | None = None,
             describe: Callable[[Mapping[str, Any]], Any] = plain) -> list[Outcome]:
    """Run ``fn(**task)`` for every task; returns one outcome per task, in task order.

    Args:
        fn: module-level function (picklable by reference) returning a plain dict.
        tasks: keyword arguments of each run (plain data: dicts, dataclasses, numbers).
        mode: ``"serial"``, ``"processes"`` or ``"dask"`` (implied by ``dask``).
        workers: local worker processes (default: CPU count; ignored otherwise).
        dask: scheduler address (``"tcp://host:8786"``) or a ``distributed.Client``.
        progress: called as ``progress(done, total, outcome)`` after each run.
        describe: task → plain parameters recorded in each outcome (default :func:`plain`).

    Returns:
        dicts ``{index, ok, params, result, error, traceback, wall_s, pid}``: ``result`` is the
        run's dict (None if it failed), ``error`` the message (None if it succeeded).
    """
    if dask is not None:
        mode = "dask"
    if mode not in MODES:
        raise SweepError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "dask" and dask is None:
        raise SweepError("mode 'dask' needs a scheduler address or a Client")
    tasks = list(tasks)
    outcomes: list[Outcome | None] = [None] * len(tasks)
    done = 0

    def report(out: Outcome) -> None:
        nonlocal done
        out["params"] = describe(tasks[out["index"]])
        outcomes[out["index"]] = out
        done += 1
        if progress is not None:
            progress(done, len(tasks), out)

    if not tasks:
        return []
    if mode == "serial":
        _serial(fn, tasks, report)
    elif mode == "processes":
        _processes(fn, tasks, report, workers)
    else:
        _dask(fn, tasks, report, dask)
    return [o if o is not None else {**_lost(i, "no result"), "params": describe(tasks[i])}
            for i, o in enumerate(outcomes)]


def succeeded(outcomes: Sequence[Outcome]) -> list[Outcome]:
    return [o for o in outcomes if o["ok"]]


def failed(outcomes: Sequence[Outcome]) -> list[Outcome]:
    return [o for o in outcomes if not o["ok"]]


def print_progress(label: Callable[[int], str] = str, stream: TextIO | None = None) -> Progress:
    """A progress callback: one line ``[done/total] label(index)  ok|FAILED  wall`` per run
    (above a bar of the runs done on a terminal; see :class:`hil.progress.Progress`)."""
    out = stream or sys.stderr
    state: dict[str, Any] = {}

    def cb(done: int, total: int, o: Outcome) -> None:
        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = ProgressDisplay(total, describe=lambda v: f"{v:.0f}/{total} runs", stream=out)
        width = len(str(total))
        result = "ok" if o["ok"] else f"FAILED: {o['error']}"
        bar.update(done, note=f"  [{done:{width}d}/{total}] {label(o['index'])}  {result}  ({o['wall_s']:.2f} s)")
        if done >= total:
            bar.close(done=True, value=done)

    return cb


# ---------------------------------------------------------------------------- grids
def grid_points(axes: Mapping[str, Sequence[Any]], fixed: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """The Cartesian product of ``axes`` (name → list of values), each merged over ``fixed``.

    The first axis varies slowest (as nested loops in the order given).
    """
    for name, values in axes.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise GridFileError(f"grid axis '{name}': must be a non-empty list, got {values!r}")
    base = dict(fixed or {})
    names = list(axes)
    return [{**base, **dict(zip(names, combo))} for combo in itertools.product(*(axes[n] for n in names))]


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables as dotted names: ``plant.payload_kg = [..]`` → ``"plant.payload_kg"``."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def load_grid(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """Read a grid TOML file: ``[grid]`` (name → list) and optional ``[fixed]`` (name → value);
    nested tables become dotted names (``plant.noise_std_mps2``).

    Returns ``(axes, fixed)``; errors name the file and the key.
    """
    path = Path(path)
    data = read_toml(path, GridFileError, "grid file")
    unknown = set(data) - {"grid", "fixed"}
    if unknown:
        raise GridFileError(f"{path}: unknown table '{sorted(unknown)[0]}' (known: grid, fixed)")
    axes, fixed = data.get("grid", {}), data.get("fixed", {})
    if not isinstance(axes, dict) or not axes:
        raise GridFileError(f"{path}: needs a [grid] table with at least one list")
    if not isinstance(fixed, dict):
        raise GridFileError(f"{path}: [fixed] must be a table")
    axes, fixed = _flatten(axes), _flatten(fixed)
    for name, values in axes.items():
        if not isinstance(values, list) or not values:
            raise GridFileError(f"{path}: key 'grid.{name}': must be a non-empty list")
    both = set(axes) & set(fixed)
    if both:
        raise GridFileError(f"{path}: key '{sorted(both)[0]}' is both in [grid] and [fixed]")
    return {k: list(v) for k, v in axes.items()}, dict(fixed)
