"""Every samples format, read by extension or content (`fitting.formats`), the `convert`
round trips, and bad files named and refused: CSV angles out of range, malformed metadata,
`.npz` files that would expand into gigabytes, every reader error a `SamplesFileError`."""

from __future__ import annotations

import io
import json
import re
import tracemalloc
import zipfile

import numpy as np
import pytest

from common import memory
from fitting import Samples, csv_format, formats, merl, plans, save
from fitting.samples import SamplesFileError, SamplesFileNotFound, load


def _samples(n=300, seed=3):
    plan = plans.uniform(n, seed=seed)
    value = np.tile([0.2, 0.1, 0.05], (n, 1)) * (1.0 + plan.wi[:, 2:3])
    return Samples(plan.wi, plan.wo, value, plan.weight, {"source": "test", "note": [1, 2]})


@pytest.fixture(scope="module")
def merl_file(tmp_path_factory):
    """A MERL table (values of a Lambertian surface, a few invalid cells)."""
    table = np.broadcast_to((np.array([0.5, 0.4, 0.3]) / np.pi)[:, None, None, None],
                            (3, *merl.CELLS)).copy()
    table[:, 3, 4, 5] = -1.0
    return merl.write_table(tmp_path_factory.mktemp("merl") / "white.binary", table)


def test_detect_by_extension_and_by_content(tmp_path, merl_file):
    s = _samples()
    npz, csv = save(s, tmp_path / "a.npz"), csv_format.save(s, tmp_path / "a.csv")
    assert formats.detect(npz) == "npz" and formats.detect(csv) == "csv"
    assert formats.detect(merl_file) == "merl"
    for source, name in ((npz, "npz"), (csv, "csv"), (merl_file, "merl")):
        unnamed = tmp_path / f"unnamed_{name}.dat"
        unnamed.write_bytes(source.read_bytes())
        assert formats.detect(unnamed) == name
    binary = tmp_path / "noise.dat"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(SamplesFileError, match="noise.dat: not a samples file: neither"):
        formats.read(binary)
    with pytest.raises(SamplesFileNotFound, match="missing.npz: no such samples file"):
        formats.read(tmp_path / "missing.npz")
    with pytest.raises(SamplesFileError, match="is a directory, not a samples file"):
        formats.read(tmp_path)


def test_read_every_format(tmp_path, merl_file):
    s = _samples()
    for name in ("a.npz", "a.csv"):
        t = formats.read(formats.write(s, tmp_path / name))
        assert len(t) == len(s) and np.array_equal(t.value, s.value)
    m = formats.read(merl_file)
    assert m.meta["source"]["kind"] == "merl" and m.meta["dropped"]["invalid"] == 1
    np.testing.assert_allclose(m.value[0], np.array([0.5, 0.4, 0.3]) / np.pi)


def test_convert_round_trips(tmp_path, merl_file):
    s = _samples()
    npz = save(s, tmp_path / "s.npz")
    formats.convert(npz, tmp_path / "s.csv")
    back = formats.convert(tmp_path / "s.csv", tmp_path / "back.npz")
    again = load(tmp_path / "back.npz")
    assert np.array_equal(again.value, s.value) and np.array_equal(again.weight, s.weight)
    assert np.allclose(again.wi, s.wi, atol=1e-13, rtol=0) and again.meta == s.meta
    assert len(back) == len(s)
    formats.convert(npz, tmp_path / "copy.npz")
    copy = load(tmp_path / "copy.npz")
    assert np.array_equal(copy.wi, s.wi) and copy.meta == s.meta
    # MERL -> npz -> MERL -> samples: identical samples
    first = formats.convert(merl_file, tmp_path / "m.npz")
    formats.convert(tmp_path / "m.npz", tmp_path / "m.binary")
    second = formats.read(tmp_path / "m.binary")
    assert np.array_equal(second.value, first.value) and np.array_equal(second.wi, first.wi)
    with pytest.raises(ValueError, match="cannot tell the format from the extension .txt"):
        formats.convert(npz, tmp_path / "s.txt")
    with pytest.raises(ValueError, match="unknown samples format 'json'"):
        formats.convert(npz, tmp_path / "s.txt", target_format="json")


@pytest.mark.parametrize("theta", ["300", "1e6", "-90", "180"])
def test_csv_angles_outside_the_documented_range_are_refused(tmp_path, theta):
    path = tmp_path / "angles.csv"
    path.write_text("theta_i,phi_i,theta_o,phi_o,r,g,b\n"
                    "10,0,20,180,0.1,0.1,0.1\n"
                    f"{theta},0,20,180,0.1,0.1,0.1\n")
    with pytest.raises(SamplesFileError,
                       match=rf"angles.csv: data row 1 .*theta_i = {re.escape(f'{float(theta):g}')} "
                             "degrees"):
        csv_format.load(path)
    kept = csv_format.load(path, drop_below_horizon=True)
    assert len(kept) == 1 and kept.meta["dropped"]["below_horizon"] == 1


def test_csv_negative_theta_inside_the_range_is_the_mirrored_direction(tmp_path):
    path = tmp_path / "neg.csv"
    path.write_text("theta_i,phi_i,theta_o,phi_o,r,g,b\n-30,0,30,0,0.1,0.1,0.1\n")
    s = csv_format.load(path)
    np.testing.assert_allclose(s.wi[0], [-0.5, 0.0, np.sqrt(3) / 2], atol=1e-15)


@pytest.mark.parametrize("meta", ["[1, 2]", "3", '"text"', "null"])
def test_csv_metadata_must_be_an_object(tmp_path, meta):
    path = tmp_path / "meta.csv"
    path.write_text(f"# meta: {meta}\ntheta_i,phi_i,theta_o,phi_o,r,g,b\n10,0,20,180,1,1,1\n")
    with pytest.raises(SamplesFileError, match="meta.csv: line 1: metadata must be a JSON object"):
        csv_format.load(path)


def _npz(path, **members):
    with open(path, "wb") as fh:
        np.savez(fh, **members)
    return path


def _members(s: Samples) -> dict:
    return dict(wi=s.wi, wo=s.wo, value=s.value, weight=s.weight,
                meta=np.array(json.dumps(s.meta)), format=np.array("brdf-workbench samples"),
                version=np.array(1))


@pytest.mark.parametrize("name, value, message", [
    ("version", np.array([1, 2]), r"version: expected a single integer, got an array of shape \(2,\)"),
    ("version", np.array("1"), "version: expected a single integer"),
    ("format", np.array(["brdf-workbench samples"] * 2), "format: expected a single string"),
    ("meta", np.array(["{}", "{}"]), "meta: expected a single string"),
    ("meta", np.array("[1, 2]"), "meta: must be a dict, got list"),
])
def test_npz_malformed_members_are_named(tmp_path, name, value, message):
    members = {**_members(_samples(50)), name: value}
    path = _npz(tmp_path / "bad.npz", **members)
    with pytest.raises(SamplesFileError, match=f"bad.npz: .*{message}"):
        load(path)


@pytest.mark.parametrize("kind", ["no version", "empty", "truncated", "not a zip", "pickled"])
def test_every_npz_reader_error_is_a_samples_file_error(tmp_path, kind):
    good = save(_samples(50), tmp_path / "good.npz")
    path = tmp_path / "bad.npz"
    if kind == "no version":
        members = _members(_samples(50))
        del members["version"]
        _npz(path, **members)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif kind == "not a zip":
        path.write_text("theta_i,phi_i\n")
    else:
        _npz(path, **{**_members(_samples(50)), "wi": np.array([None], dtype=object)})
    with pytest.raises(SamplesFileError) as info:
        load(path)
    assert str(info.value).startswith(f"{path}: ") and info.value.path == path


def test_npz_reads_only_the_named_members(tmp_path):
    """A 200 MB member of zeros compresses to a small file; it is never decompressed."""
    path = save(_samples(50), tmp_path / "extra.npz")
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as archive:
        buf = io.BytesIO()
        np.save(buf, np.zeros(25_000_000))
        archive.writestr("huge.npy", buf.getvalue())
    assert path.stat().st_size < 1_000_000
    tracemalloc.start()
    try:
        s = load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(s) == 50 and peak < 20_000_000, peak


def test_npz_member_sizes_are_checked_before_reading(tmp_path):
    path = save(_samples(2000), tmp_path / "s.npz")
    with memory.limited(10_000), pytest.raises(memory.MemoryLimitError,
                                               match=r"reading .*s.npz .* needs about"):
        load(path)
    assert len(load(path)) == 2000


@pytest.mark.parametrize("spreadsheet", ["bom", "crlf", "spaces", "quotes", "all"])
def test_csv_as_spreadsheets_write_it_reads_as_the_plain_file(tmp_path, spreadsheet):
    """A byte-order mark (Excel's "CSV UTF-8"), CRLF line ends, and header names with spaces
    or double quotes around them read as the plain file does, with and without metadata;
    `inspect` reads them too."""
    from typer.testing import CliRunner

    from fitting.cli import app

    plain = csv_format.save(_samples(40), tmp_path / "plain.csv")
    lines = plain.read_text().splitlines()
    for with_meta in (True, False):
        rows = lines if with_meta else lines[1:]
        header = 1 if with_meta else 0
        names = rows[header].split(",")
        if spreadsheet in ("spaces", "all"):
            names = [f"  {n} " for n in names]
        if spreadsheet in ("quotes", "all"):
            names = [f'"{n}"' for n in names]
        rows = [*rows[:header], ",".join(names), *rows[header + 1:]]
        end = "\r\n" if spreadsheet in ("crlf", "all") else "\n"
        bom = b"\xef\xbb\xbf" if spreadsheet in ("bom", "all") else b""
        sheet = tmp_path / f"sheet_{with_meta}.csv"
        sheet.write_bytes(bom + end.join(rows).encode() + end.encode())
        got, want = formats.read(sheet), formats.read(plain)
        for field in ("wi", "wo", "value", "weight"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
        if with_meta:
            assert got.meta["note"] == [1, 2]
        r = CliRunner().invoke(app, ["inspect", str(sheet)])
        assert r.exit_code == 0, r.output


def test_csv_metadata_nested_too_deep_is_named(tmp_path):
    path = tmp_path / "deep.csv"
    path.write_text("# meta: " + "[" * 100_000 + "]" * 100_000 + "\n"
                    + ",".join(csv_format.COLUMNS) + "\n10,0,20,0,0.1,0.1,0.1\n")
    with pytest.raises(SamplesFileError, match="deep.csv: line 1: metadata is not valid JSON "
                                               r"\(JSON nested deeper than 64 levels\)"):
        formats.read(path)
