"""Units of work and where they run: in this process, or on a Dask cluster.

A **unit** (`Unit`) is one call `fn(*args)` of a module-level function, a pure function of
its inputs: it reads no file the caller did not name in its arguments, writes nothing, and
returns a plain result (arrays, dicts). Its `key` is a content hash of everything it reads:
it names the unit on the cluster and in the caller's cache, so that two units of one key are
one computation. An input that many units share (a scene) is a `Shared`: it goes to the
cluster once, as a task of its own, and the units that take it receive its value; if the
worker holding it dies, the scheduler recomputes it from that task.

`Runner.run(units, on_result=...)` runs units and returns one `Outcome` per unit, in order:

- **In this process** (`Runner()`, no client; Dask is not imported): one after the other.
- **On a cluster** (`Runner(client)`, a `distributed.Client`: `common.cluster`): all are
  submitted at once and their results gathered as they finish. `on_result(unit, value)` runs
  in this process (the coordinator) as each unit finishes, so the caller writes its cache
  entry then: an interrupted batch keeps every unit that finished, and only the coordinator
  ever writes.

**Faults.** A unit that raises is an outcome with its `error` (`Type: message`) and
`traceback`; the others go on. On a cluster it is first tried again, up to `retries` more
times, each time on a worker it has not failed on (while there is one), since a fault may be
the worker's (a full disk, a broken GPU). A worker that dies loses only the units it was
running: the scheduler runs them again elsewhere (Dask's `distributed.scheduler.allowed-failures`
deaths per unit at most; after that the unit fails with `KilledWorker`). The results of units
that finished are gathered as they finish, so a death costs no finished work.

**Memory.** A limit set with `common.memory.limited` around `run` (the commands'
`--max-memory`) applies to each unit on the workers too.

**Progress** (`progress=True`): a bar (`common.progress`: one line per run where the
output is not a terminal) of units finished, with the units `running` on the
cluster (those its workers are executing, as the scheduler sees them, polled twice a second)
and those `failed`.
"""

from __future__ import annotations

import dataclasses
import threading
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from common import memory
from common.progress import progress_bar

RETRIES = 2
"""Further tries of a failing unit on a cluster, each on another worker."""
POLL_S = 0.5
"""Seconds between two looks at what the cluster is running (the progress bar)."""


@dataclasses.dataclass(frozen=True)
class Shared:
    """An input that many units take, sent to the cluster once: `key` (a content hash of
    `value`) names it there."""

    key: str
    value: Any = dataclasses.field(repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class Unit:
    """One unit of work: `fn(*args)` (module docstring). `key`: the content hash of its
    inputs; `label`: what it is, for messages."""

    key: str
    fn: Callable
    args: tuple = ()
    label: str = ""


@dataclasses.dataclass
class Outcome:
    """What became of one unit: its `value`, or its `error` and `traceback`; how many
    `attempts` it took and the workers it failed on (`failed_on`; none in this process)."""

    unit: Unit
    value: Any = None
    error: str | None = None
    traceback: str | None = None
    attempts: int = 1
    failed_on: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclasses.dataclass(frozen=True)
class _Failure:
    """A unit's exception, as its worker returns it (so the coordinator knows the worker)."""

    error: str
    traceback: str
    worker: str


def _message(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _call(fn: Callable, args: tuple, limit: int | None):
    with memory.limited(limit):
        return fn(*args)


def _execute(fn: Callable, limit: int | None, *args):
    """A unit on a worker: its value, or a `_Failure` naming the worker."""
    from distributed import get_worker

    try:
        return _call(fn, args, limit)
    except Exception as exc:  # noqa: BLE001 - every failure of a unit is its outcome
        return _Failure(_message(exc), traceback.format_exc(), get_worker().address)


def _identity(value):
    return value


def _executing(keys: set, dask_scheduler=None) -> int:
    """On the scheduler: how many of `keys` its workers are executing now (not merely
    holding in their queues)."""
    return sum(ts.key in keys for ws in dask_scheduler.workers.values() for ts in ws.executing)


class Runner:
    """Where units run (module docstring).

    **Arguments:**

    - `client`: a `distributed.Client`, or None for this process.
    - `retries`: further tries of a failing unit on a cluster.
    - `progress`: show a progress bar per `run`.
    """

    def __init__(self, client=None, *, retries: int = RETRIES, progress: bool = False):
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.client, self.retries, self.progress = client, retries, progress

    def run(self, units: Sequence[Unit], on_result: Callable[[Unit, Any], None] | None = None,
            desc: str = "units") -> list[Outcome]:
        """Run `units`; `on_result(unit, value)` as each one succeeds. Returns one `Outcome`
        per unit, in order. Units of one key run once (their outcomes are shared)."""
        unique = list({u.key: u for u in units}.values())
        with progress_bar(total=len(unique), desc=desc, unit="units",
                          enabled=self.progress and bool(unique), leave=False) as bar:
            if self.client is None:
                found = self._here(unique, on_result, bar)
            else:
                found = _ClusterRun(self.client, self.retries, on_result, bar).run(unique)
        return [found[u.key] for u in units]

    def _here(self, units, on_result, bar) -> dict[str, Outcome]:
        found, failed = {}, 0
        limit = memory.explicit_limit()
        for unit in units:
            bar.set_postfix(running=1, failed=failed)
            try:
                value = _call(unit.fn, _resolve_here(unit.args), limit)
            except Exception as exc:  # noqa: BLE001 - every failure of a unit is its outcome
                outcome = Outcome(unit, error=_message(exc), traceback=traceback.format_exc())
            else:
                outcome = _finished(unit, value, on_result, 1, ())
            failed += not outcome.ok
            found[unit.key] = outcome
            bar.update()
        bar.set_postfix(running=0, failed=failed)
        return found


def _finished(unit: Unit, value, on_result, attempts: int, failed_on: tuple) -> Outcome:
    """The outcome of a unit that returned `value`, after `on_result` (whose own failure, a
    cache that cannot be written, makes the unit's)."""
    try:
        if on_result is not None:
            on_result(unit, value)
    except Exception as exc:  # noqa: BLE001 - reported as the unit's failure
        return Outcome(unit, error=f"keeping the result: {_message(exc)}",
                       traceback=traceback.format_exc(), attempts=attempts,
                       failed_on=failed_on)
    return Outcome(unit, value, attempts=attempts, failed_on=failed_on)


def _resolve_here(args: tuple) -> tuple:
    return tuple(a.value if isinstance(a, Shared) else a for a in args)


class _ClusterRun:
    """One `Runner.run` on a cluster: submit, gather as finished, retry elsewhere."""

    def __init__(self, client, retries, on_result, bar):
        self.client, self.retries, self.on_result, self.bar = client, retries, on_result, bar
        self.limit = memory.explicit_limit()
        self.shared: dict[str, Any] = {}
        self.failed = 0

    def _args(self, unit: Unit) -> tuple:
        out = []
        for a in unit.args:
            if isinstance(a, Shared):
                if a.key not in self.shared:
                    self.shared[a.key] = self.client.submit(
                        _identity, a.value, key=f"input-{a.key}", pure=False)
                a = self.shared[a.key]
            out.append(a)
        return tuple(out)

    def _submit(self, unit: Unit, attempt: int, avoid: tuple[str, ...]):
        workers = [w for w in self.client.scheduler_info(n_workers=-1)["workers"]
                   if w not in avoid] if avoid else None
        key = unit.key if attempt == 1 else f"{unit.key}-try{attempt}"
        placement = {"workers": workers, "allow_other_workers": True} if workers else {}
        return self.client.submit(_execute, unit.fn, self.limit, *self._args(unit), key=key,
                                  pure=False, **placement)

    def run(self, units: Sequence[Unit]) -> dict[str, Outcome]:
        from distributed import as_completed

        state = {}  # future -> (unit, attempt, workers that failed it)
        for unit in units:
            state[self._submit(unit, 1, ())] = (unit, 1, ())
        stop = threading.Event()
        watcher = threading.Thread(target=self._watch, args=(state, stop), daemon=True)
        if self.bar.live:  # only a redrawn bar shows the scheduler's view as it changes
            watcher.start()
        found: dict[str, Outcome] = {}
        try:
            queue = as_completed(list(state))
            for future in queue:
                unit, attempt, tried = state.pop(future)
                outcome, failed_on = self._outcome(future, unit, attempt, tried)
                future.release()
                if outcome is None:  # tried again elsewhere
                    retry = self._submit(unit, attempt + 1, tried + (failed_on,))
                    state[retry] = (unit, attempt + 1, tried + (failed_on,))
                    queue.add(retry)
                    continue
                self.failed += not outcome.ok
                found[unit.key] = outcome
                self.bar.update()
        finally:
            stop.set()
            if watcher.is_alive():
                watcher.join()
            for future in [*state, *self.shared.values()]:
                future.release()
        self.bar.set_postfix(running=0, failed=self.failed)
        return found

    def _outcome(self, future, unit, attempt, tried) -> tuple[Outcome | None, str | None]:
        """`(outcome, None)`, or `(None, worker)` when the unit failed on `worker` and is to
        be tried again."""
        try:
            value = future.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost scheduler, ...
            return Outcome(unit, error=_message(exc), traceback=traceback.format_exc(),
                           attempts=attempt, failed_on=tried), None
        if isinstance(value, _Failure):
            if attempt <= self.retries:
                return None, value.worker
            return Outcome(unit, error=value.error, traceback=value.traceback,
                           attempts=attempt, failed_on=tried + (value.worker,)), None
        return _finished(unit, value, self.on_result, attempt, tried), None

    def _watch(self, state: dict, stop: threading.Event) -> None:
        """Show how many of this run's units the cluster is running, until `stop`."""
        while not stop.wait(POLL_S):
            try:
                keys = {f.key for f in list(state)}
                running = self.client.run_on_scheduler(_executing, keys)
            except Exception:  # noqa: BLE001 - the bar is best effort; the run goes on
                continue
            self.bar.set_postfix(running=running, failed=self.failed)
