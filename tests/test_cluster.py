"""Units of work on a Dask cluster: the same results as in this process, and faults that lose
nothing (`common.units`, `common.cluster`, `fitting.units`, `renderer.compare.units`).

One `LocalCluster` of 2 worker processes serves the module (`common.cluster.local_cluster`,
one CPU each). Workers read the persistent compilation cache that the in-process reference
runs fill, so they load the fit and render kernels instead of compiling them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest
from conftest import ROOT
from typer.testing import CliRunner

from common.units import RETRIES, Runner, Unit
from fitting import Samples, plans, save

pytest.importorskip("distributed")

FIT_OPTIONS = dict(starts=2, progress=False, group_size=2)


def raise_on(value: int, bad: int) -> int:
    """A unit: `value` squared, or `ValueError` for `bad`."""
    if value == bad:
        raise ValueError(f"unit {value} is bad")
    return value * value


@pytest.fixture(scope="module")
def client():
    import cloudpickle
    from distributed import Client

    from common.cluster import local_cluster

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    with local_cluster(2, threads=1) as cluster, Client(cluster) as c:
        c.wait_for_workers(2)
        yield c


@pytest.fixture(scope="module")
def sample_files(tmp_path_factory):
    """Six small Lambertian sample files of different albedos (three fit groups of two)."""
    folder = tmp_path_factory.mktemp("samples")
    plan = plans.uniform(256, seed=4)
    cos_i = np.clip(plan.wi[:, 2], 0, None)
    paths = []
    for k in range(6):
        albedo = np.array([0.2 + 0.1 * k, 0.5, 0.8 - 0.1 * k])
        value = np.where(cos_i[:, None] > 0, albedo / np.pi, 0.0)
        path = folder / f"m{k}.npz"
        save(Samples(plan.wi, plan.wo, value, plan.weight), path)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def fits_here(sample_files):
    from fitting.batch import fit_files

    return _fit_dicts(fit_files(sample_files, ["lambert"], **FIT_OPTIONS))


def _fit_dicts(files) -> list[dict]:
    """Every fit's parameters and losses (what must not depend on where it ran)."""
    assert all(f.ok for f in files), [f.error for f in files]
    return [{"params": r.params, "losses": r.losses, "status": r.status}
            for f in files for r in f.results]


def test_workers_are_set_up_before_jax(client):
    """Each worker ran the preload: one CPU of its own, JAX imported after it."""
    from common import worker_setup

    found = list(client.run(worker_setup.settings).values())
    assert len(found) == 2 and all(s is not None for s in found)
    assert all(s["threads"] == 1 and not s["jax_imported_first"] for s in found)
    assert len({tuple(s["cpus"]) for s in found}) == min(2, len(os.sched_getaffinity(0)))


def test_fits_on_the_cluster_are_those_of_this_process(client, sample_files, fits_here):
    from fitting.batch import fit_files

    there = _fit_dicts(fit_files(sample_files, ["lambert"], client=client, **FIT_OPTIONS))
    assert json.dumps(there, sort_keys=True) == json.dumps(fits_here, sort_keys=True)


def test_a_killed_worker_loses_only_its_units(client, sample_files, monkeypatch):
    """One worker is killed while it runs a fit group: the group runs again, and the batch
    ends with every fit, identical to this process's."""
    from fitting import units
    from fitting.batch import fit_files

    real = units.fit_group

    def slow(model, sets, spec):  # long enough to be caught running
        time.sleep(1.0)
        return real(model, sets, spec)

    monkeypatch.setattr(units, "fit_group", slow)
    before = set(client.scheduler_info(n_workers=-1)["workers"])
    killed = []

    def kill_a_busy_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.02)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    options = {**FIT_OPTIONS, "seed": 5}  # units that no worker holds the result of
    files = fit_files(sample_files, ["lambert"], client=client, **options)
    killer.join()
    assert killed and killed[0] in before
    client.wait_for_workers(2)  # the nanny restarts it, under a new address
    assert killed[0] not in client.scheduler_info(n_workers=-1)["workers"]
    monkeypatch.undo()
    here = _fit_dicts(fit_files(sample_files, ["lambert"], **options))
    assert json.dumps(_fit_dicts(files), sort_keys=True) == json.dumps(here, sort_keys=True)


def test_a_raising_unit_is_reported_and_the_others_go_on(client):
    units = [Unit(f"square-{v}", raise_on, (v, 3), f"square {v}") for v in range(6)]
    outcomes = Runner(client).run(units)
    assert [o.value for o in outcomes if o.ok] == [0, 1, 4, 16, 25]
    (bad,) = [o for o in outcomes if not o.ok]
    assert bad.unit.label == "square 3" and bad.error == "ValueError: unit 3 is bad"
    assert "raise ValueError" in bad.traceback
    assert bad.attempts == RETRIES + 1  # tried again on the other worker, then given up
    assert len(set(bad.failed_on)) == 2
    here = Runner().run(units)  # in this process: the same outcomes, one attempt
    assert [o.value for o in here] == [o.value for o in outcomes]
    assert here[3].error == bad.error and here[3].attempts == 1


def test_a_failed_fit_group_is_reported_for_its_files_only(client, sample_files, monkeypatch):
    """A group that raises on every worker fails its files; the other groups' fits stand."""
    from fitting import batch, units

    real = units.fit_group

    def fails_with_m2(model, sets, spec):  # m2: red albedo 0.4
        if any(abs(float(np.max(s.value[:, 0])) * np.pi - 0.4) < 1e-6 for s in sets):
            raise RuntimeError("this group's worker has a full disk")
        return real(model, sets, spec)

    monkeypatch.setattr(units, "fit_group", fails_with_m2)
    files = batch.fit_files(sample_files, ["lambert"], client=client, **FIT_OPTIONS)
    failed = [f for f in files if not f.ok]
    assert [f.path.name for f in failed] == ["m2.npz", "m3.npz"]
    assert all("RuntimeError: this group's worker has a full disk" in f.error for f in failed)
    assert all(f.ok and len(f.results) == 1 for f in files if f not in failed)


def test_an_interrupted_batch_resumes_and_a_corrupt_entry_is_recomputed(
        sample_files, fits_here, tmp_path, monkeypatch):
    from fitting import batch, units

    cache = tmp_path / "cache"
    batch.fit_files(sample_files, ["lambert"], cache_dir=cache, **FIT_OPTIONS)
    entries = sorted((cache / "fit-groups").glob("*.json"))
    assert len(entries) == 3 and not list(cache.rglob("*.tmp"))
    entries[0].unlink()  # a batch interrupted before its first group was kept
    entries[1].write_text('[{"model": "lambert", "par')  # a half-written file
    ran = []
    real = units.fit_batch
    monkeypatch.setattr(units, "fit_batch", lambda *a, **k: ran.append(1) or real(*a, **k))
    with pytest.warns(UserWarning, match="does not load"):
        files = batch.fit_files(sample_files, ["lambert"], cache_dir=cache, **FIT_OPTIONS)
    assert len(ran) == 2  # the missing and the corrupt group; the third is read back
    assert json.dumps(_fit_dicts(files), sort_keys=True) == json.dumps(fits_here,
                                                                       sort_keys=True)
    assert len(list((cache / "fit-groups").glob("*.json"))) == 3


# -- renders ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene_parts():
    from brdf import Lambertian
    from renderer import trace
    from renderer.scene import MaterialLayout
    from renderer.usd import load_stage

    scene = load_stage(ROOT / "scenes" / "glossy-corner.usda").scene
    name = scene.materials[0].name
    swap = {name: Lambertian(np.array([0.9, 0.1, 0.1], np.float32))}
    layout = MaterialLayout.of([[r.model for r in scene.materials],
                                [swap.get(r.name, r.model) for r in scene.materials]])
    scene = dataclasses.replace(scene, layout=layout)
    return scene, trace.build(scene.geometry), swap


def _renders(scene_parts, runner=None, cache=None):
    from renderer.compare.paired import PairedRenders

    scene, tree, swap = scene_parts
    renders = PairedRenders(scene, tree, width=12, height=12, spp_per_batch=2, seed=0,
                            max_depth=3, runner=runner, cache=cache, scene_key="test")
    # the OpenGL mode: the cheapest kernel to compile, and the one whose workers open the stage
    wanted = [("opengl", "truth", {}, 3), ("opengl", "swap", swap, 3)]
    renders.prefetch(wanted)
    return renders, {name: renders.batches(mode, name, models, count)
                     for mode, name, models, count in wanted}


def test_renders_on_the_cluster_are_those_of_this_process(client, scene_parts, tmp_path):
    from common.content_cache import Cache

    _, here = _renders(scene_parts, cache=Cache(tmp_path))
    renders, there = _renders(scene_parts, Runner(client))
    for name in here:
        np.testing.assert_array_equal(there[name], here[name])
    assert renders.costs["opengl"].renders == 6
    assert not np.array_equal(here["truth"], here["swap"])  # the swap is rendered


def test_a_corrupt_render_is_recomputed(scene_parts, tmp_path):
    from common.content_cache import Cache

    cache = Cache(tmp_path)
    _, first = _renders(scene_parts, cache=cache)
    stored = sorted((tmp_path / "renders").glob("*.npz"))
    assert len(stored) == 6
    stored[0].write_bytes(stored[0].read_bytes()[:100])  # truncated
    with pytest.warns(UserWarning, match="does not load"):
        renders, again = _renders(scene_parts, cache=cache)
    assert renders.costs["opengl"].renders == 1 and renders.costs["opengl"].cached == 5
    for name in first:
        np.testing.assert_array_equal(again[name], first[name])


# -- the commands ----------------------------------------------------------------------------


def test_fit_command_on_a_running_cluster(client, sample_files, fits_here, tmp_path):
    from fitting.cli import app
    from fitting.result import load_results

    out = tmp_path / "fits.json"
    address = client.scheduler.address
    r = CliRunner().invoke(app, ["fit", *map(str, sample_files), "--model", "lambert",
                                 "--starts", "2", "-o", str(out), "--no-progress",
                                 "--cluster", address])
    assert r.exit_code == 0, r.output
    got = load_results(out)  # one group of six: the same fits up to rounding
    assert len(got) == len(fits_here)
    for x, d in zip(got, fits_here, strict=True):
        np.testing.assert_allclose(x.params["albedo"], d["params"]["albedo"], rtol=1e-5)


def test_workers_and_cluster_together_are_refused():
    from fitting.cli import app

    r = CliRunner().invoke(app, ["fit", "a.npz", "--workers", "2", "--cluster",
                                 "tcp://localhost:1"])
    assert r.exit_code == 2 and "not both" in r.output


# -- hostile input: addresses, worker counts, timeouts ----------------------------------------


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "localhost:8786", "tls://[::1]:8786",
                                     "inproc://10.0.0.1/4321/1", "tcp://scheduler"])
def test_scheduler_addresses_are_accepted(address):
    from common.cluster import check_address

    check_address(address)


@pytest.mark.parametrize("address", ["not a url", "foo://bar:1", "tcp://host:0", "tcp://:8786",
                                     ""])
def test_malformed_scheduler_addresses_name_the_option(address):
    from common.cluster import check_address

    with pytest.raises(ValueError, match=f"--cluster {address!r} is not a scheduler address"):
        check_address(address)


def test_an_unreachable_scheduler_fails_after_the_timeout_it_announced(tmp_path):
    """`--cluster` at a port where nothing listens: "connecting to ADDRESS..." comes first,
    then, after `--cluster-timeout` seconds, exit 1 naming the address and the option."""
    from conftest import plain_output

    from fitting.cli import app

    plan = plans.uniform(64, seed=1)
    save(Samples(plan.wi, plan.wo, np.full((len(plan), 3), 0.1), plan.weight), tmp_path / "a.npz")
    r = CliRunner().invoke(app, ["fit", str(tmp_path / "a.npz"), "--model", "lambert",
                                 "--cluster", "tcp://127.0.0.1:1", "--cluster-timeout", "0.5",
                                 "--no-progress"])
    text = plain_output(r)
    assert r.exit_code == 1, r.output
    assert text.startswith("connecting to tcp://127.0.0.1:1 (waiting up to 0.5 s)...")
    assert "--cluster tcp://127.0.0.1:1: no Dask scheduler answered within 0.5 s " \
           "(--cluster-timeout)" in text
