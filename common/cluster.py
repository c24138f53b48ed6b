"""Where a batch runs: the commands' `--workers N` and `--cluster ADDRESS`, as a Dask client.

```python
from common.cluster import cluster_client
from common.units import Runner
with cluster_client(workers=2) as client:      # None: in this process
    outcomes = Runner(client).run(units)
```

- **Neither**: no client (None); the batch runs in this process and Dask is not imported.
- **`workers=N`**: a `distributed.LocalCluster` of `N` worker processes on this machine
  (`processes=True`: each has its own JAX, GIL and compiled functions, kept for the whole
  batch), each running one unit at a time (`threads_per_worker=1`), without a dashboard. The
  CPUs this process may use are shared out among them (`common.worker_setup`): on 2 cores two
  workers get one core each, for JAX's thread pools and Embree's ray threads alike.
- The commands refuse `--workers N` above `max_workers()` (`check_worker_count`): the CPUs
  this process may use, or fewer where the available memory holds fewer worker processes.
- **`address`**: a running scheduler (`tcp://host:8786`; `check_address` refuses a malformed
  one before anything runs; `timeout` seconds to answer, default 10) whose workers were started elsewhere
  (SLURM through dask-jobqueue, Kubernetes: `docs/cluster.md`) with `--preload
  common.worker_setup`. Each worker is asked what its set-up did; a worker started without it
  is named in a warning (its JAX would use every CPU of its machine), and a cluster whose
  workers cannot import the workbench is refused with that error.

The worker environment of a LocalCluster (`worker_environment`), set before JAX is imported
there: the CPU share, the persistent compilation cache directory of this process
(`common.compilation_cache`; workers read what the others compiled) and this process's
`XLA_FLAGS` (the same compiler flags: the same executables, hence the same results and the
same cache entries).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import warnings
from collections.abc import Iterator

from common import compilation_cache, memory, worker_setup

PRELOAD = "common.worker_setup"


DEFAULT_TIMEOUT_S = 10.0
"""Seconds to wait for a scheduler at `--cluster ADDRESS` before giving up (`--cluster-timeout`)."""
WORKER_BYTES = 1 << 29
"""The memory allowed for one worker process of a local cluster in `max_workers`: each is a
Python interpreter that imports JAX and XLA's runtime and holds its own compiled kernels."""
SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")
"""The address schemes of Dask's communication layer."""
_ADDRESS = re.compile(r"(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|"
                      r"[A-Za-z0-9_.-]+)(?::(?P<port>[0-9]{1,5}))?(?:/\S*)?")


def max_workers() -> int:
    """The most worker processes this machine can hold: no more than the CPUs this process
    may use (each worker runs one unit at a time; more would only share the CPUs) nor than
    the available memory holds at `WORKER_BYTES` each; at least 1."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    free = memory.available()
    by_memory = cpus if free is None else free // WORKER_BYTES
    return max(1, min(cpus or 1, by_memory))


def check_address(address: str) -> None:
    """`ValueError` naming `--cluster` unless `address` is a scheduler address: an optional
    scheme of `SCHEMES` (`tcp://`), a host name or IP address (`[::1]` for IPv6), an
    optional port (1 to 65535) and, for `inproc://`, a path."""
    match = _ADDRESS.fullmatch(address.strip())
    port = match and match.group("port")
    if (match is None or (match.group("scheme") or "tcp").lower() not in SCHEMES
            or (port is not None and not 0 < int(port) < 65536)):
        raise ValueError(f"--cluster {address!r} is not a scheduler address such as "
                         f"tcp://host:8786 (schemes: {', '.join(SCHEMES)})")


def check_choice(workers: int | None, address: str | None) -> None:
    """Refuse both a worker count and an address, a count below 1, or a malformed address
    (`ValueError` naming the option)."""
    if workers is not None and address is not None:
        raise ValueError("give either --workers (a local cluster) or --cluster (a running "
                         "scheduler), not both")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if address is not None:
        check_address(address)


def check_worker_count(workers: int | None) -> None:
    """Refuse (`ValueError` naming `--workers` and the number this machine holds) more
    workers than `max_workers`: the commands' cap; a library caller may oversubscribe."""
    if workers is not None and workers > (most := max_workers()):
        raise ValueError(f"--workers {workers}: this machine can hold at most {most} worker "
                         f"processes (one per CPU this process may use, "
                         f"{memory.format_size(WORKER_BYTES)} of memory each)")


def worker_environment(workers: int, threads: int | None = None) -> dict[str, str]:
    """The environment of the workers of a local cluster of `workers` processes (module
    docstring); `threads`: CPUs per worker (default: an equal share of this process's)."""
    share = threads or max(1, len(os.sched_getaffinity(0)) // workers)
    cache = compilation_cache.current_directory() or compilation_cache.cache_directory()
    env = {worker_setup.SLOTS_ENV: str(workers), worker_setup.THREADS_ENV: str(share),
           "BRDF_JAX_CACHE": str(cache), "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    if "XLA_FLAGS" in os.environ:
        env["XLA_FLAGS"] = os.environ["XLA_FLAGS"]
    return env


def local_cluster(workers: int, *, threads: int | None = None):
    """A `LocalCluster` of `workers` worker processes set up for the workbench."""
    from distributed import LocalCluster

    check_choice(workers, None)
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        env=worker_environment(workers, threads), preload=[PRELOAD],
                        dashboard_address=None, scheduler_port=0,
                        silence_logs=logging.ERROR)


def check_workers(client) -> dict[str, dict]:
    """Each worker's `common.worker_setup.settings()`; warns naming the workers without it.
    Raises `RuntimeError` when the workers cannot import the workbench."""
    try:
        found = client.run(worker_setup.settings)
    except ImportError as exc:
        raise RuntimeError(f"the cluster's workers cannot import the workbench ({exc}); "
                           "install it on them (docs/cluster.md)") from None
    missing = sorted(address for address, s in found.items() if s is None)
    if missing:
        warnings.warn(f"workers {', '.join(missing)} were started without --preload "
                      f"{PRELOAD}: their JAX and ray threads use every CPU of their machine",
                      stacklevel=2)
    return found


@contextlib.contextmanager
def cluster_client(workers: int | None = None, address: str | None = None, *,
                   threads: int | None = None,
                   timeout: float = DEFAULT_TIMEOUT_S) -> Iterator[object | None]:
    """A `distributed.Client` for `workers` local processes or the scheduler at `address`
    (None for neither), closed (and a local cluster shut down) on leaving. `OSError` naming
    the address when no scheduler answers there within `timeout` seconds."""
    check_choice(workers, address)
    if workers is None and address is None:
        yield None
        return
    from distributed import Client

    with contextlib.ExitStack() as stack:
        if address is None:
            cluster = stack.enter_context(local_cluster(workers, threads=threads))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(address, timeout=f"{timeout}s"))
            except (OSError, TimeoutError) as exc:
                raise OSError(f"--cluster {address}: no Dask scheduler answered within "
                              f"{timeout:g} s (--cluster-timeout): {exc}") from None
            check_workers(client)
        yield client
