"""Option checks shared by the `brdf-fit` and `brdf-scene` commands, run while the command
line is parsed, so that a bad value is refused (exit status 2, the option named) before any
work starts.

- `finite`: a typer callback for float options, refusing NaN and infinity (typer's `min=` and
  `max=` let NaN through, since every comparison with NaN is false).
- `non_negative_finite`: the same, and at least 0.
- `memory_limit`: the callback of `--max-memory` (`512M`, `2G`, `4e9`), to bytes.
- `usage_error(exc, option)`: a `typer.BadParameter` for an error found after parsing that is
  still the command line's fault (an output path that would overwrite an input).
- `MtlxSurface`: the `--mtlx-surface` option of the commands that write fitted USD layers
  (`both`, `open_pbr_surface` or `standard_surface`: which MaterialX surfaces they carry),
  parsed to a tuple of surface names by `mtlx_surfaces`.
- `Workers`, `Cluster`, `ClusterTimeout`: the `--workers N`, `--cluster ADDRESS` and
  `--cluster-timeout SECONDS` options of the commands whose units of work may run on a Dask
  cluster (`common.cluster`); `check_cluster`, which refuses both at once, more workers than
  the machine holds and a malformed address; `cluster_session`, which says "connecting to
  ADDRESS..." on standard error before it waits for the scheduler.
"""

from __future__ import annotations

import math
from typing import Annotated

import typer

from common.memory import parse_size

MAX_MEMORY_HELP = ("refuse work whose memory estimate exceeds this size (512M, 2G, ...); "
                   "default: the memory available")


Workers = Annotated[int | None, typer.Option(
    "--workers", min=1, metavar="N",
    help="run the units of work on a local Dask cluster of N worker processes "
         "(default: in this process)")]
Cluster = Annotated[str | None, typer.Option(
    "--cluster", metavar="ADDRESS",
    help="run the units of work on the running Dask scheduler at ADDRESS "
         "(tcp://host:8786), whose workers were started with --preload common.worker_setup")]


def check_cluster(workers: int | None, cluster: str | None) -> None:
    """A usage error for `--workers` with `--cluster`, too many workers or a malformed
    address (`common.cluster.check_choice`), naming the option at fault."""
    from common.cluster import check_choice, check_worker_count

    try:
        check_choice(workers, cluster)
        check_worker_count(workers)
    except ValueError as exc:
        option = next((o for o in ("--workers", "--cluster") if str(exc).startswith(o)),
                      "--workers / --cluster")
        raise usage_error(exc, option) from None


def cluster_session(workers: int | None, cluster: str | None, timeout: float):
    """`common.cluster.cluster_client` of the options, announcing on standard error the
    scheduler it connects to (and for how long it waits) before it waits."""
    from common.cluster import cluster_client

    if cluster is not None:
        typer.echo(f"connecting to {cluster} (waiting up to {timeout:g} s)...", err=True)
    return cluster_client(workers, cluster, timeout=timeout)


def finite(value: float | None) -> float | None:
    """`value` unless it is NaN or infinite (None passes)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def non_negative_finite(value: float | None) -> float | None:
    """`value` unless it is negative, NaN or infinite (None passes)."""
    finite(value)
    if value is not None and value < 0:
        raise typer.BadParameter(f"{value} is negative; give a number >= 0")
    return value


def positive_finite(value: float | None) -> float | None:
    """`value` unless it is not a finite number > 0 (None passes)."""
    finite(value)
    if value is not None and value <= 0:
        raise typer.BadParameter(f"{value} is not positive")
    return value


ClusterTimeout = Annotated[float, typer.Option(
    "--cluster-timeout", metavar="SECONDS", callback=positive_finite,
    help="--cluster: seconds to wait for the scheduler to answer")]
"""The option's default is `common.cluster.DEFAULT_TIMEOUT_S`."""


def memory_limit(value: str | None) -> int | None:
    """Bytes of a `--max-memory` size (None: no explicit limit)."""
    if value is None:
        return None
    try:
        return parse_size(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def usage_error(exc: Exception, option: str) -> typer.BadParameter:
    """`exc` as a usage error of `option` (typer prints it and exits with status 2)."""
    return typer.BadParameter(str(exc), param_hint=option)


MTLX_SURFACE_CHOICES = {"both": ("open_pbr_surface", "standard_surface"),
                        "open_pbr_surface": ("open_pbr_surface",),
                        "standard_surface": ("standard_surface",)}
"""`--mtlx-surface` value -> the MaterialX surfaces written, the first selected by default."""


def mtlx_surface_choice(value: str) -> str:
    """`value` unless it is not one of `MTLX_SURFACE_CHOICES` (the option's callback)."""
    if value not in MTLX_SURFACE_CHOICES:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(MTLX_SURFACE_CHOICES)}")
    return value


def mtlx_surfaces(value: str) -> tuple[str, ...]:
    """The surfaces of a checked `--mtlx-surface` value (`MTLX_SURFACE_CHOICES`)."""
    return MTLX_SURFACE_CHOICES[mtlx_surface_choice(value)]


MtlxSurface = Annotated[str, typer.Option(
    "--mtlx-surface", metavar="SURFACE", callback=mtlx_surface_choice,
    help="MaterialX surfaces of the fitted USD layers: both (open_pbr_surface selected, "
         "standard_surface as the variant beside it), open_pbr_surface or standard_surface")]
