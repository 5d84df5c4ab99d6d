"""Fuzzed inputs (hypothesis, bounded time): malformed scene specs, inference specs, image files
and command lines get a named error -- never a traceback from inside JAX, a hang, or a
partial output file. The table of what was tried is in tests/fuzz/README.md."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pmastro import spec
from pmastro.cli import main as cli_main
from pmastro.io import read_exr

ROOT = Path(__file__).parents[2]
SCENE = (ROOT / "models" / "nebulae" / "reflection_star.toml").read_text()
SCENE_D = tomllib.loads(SCENE)
FAST = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

# values that break type, range or finiteness of a field
BAD = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                st.lists(st.floats(allow_nan=True), max_size=4),
                st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))


def _paths(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list) and d and isinstance(d[0], dict):
        for i, v in enumerate(d):
            yield from _paths(v, prefix + (i,))
    else:
        yield prefix


LEAVES = list(_paths(SCENE_D))


def _set(d, path, value):
    for k in path[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[path[-1]]
    else:
        d[path[-1]] = value


_DELETE = object()


def _toml(v):
    import json

    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, int):
        return str(v)
    return json.dumps(v)


def _dump(d):
    """TOML text of a spec: top-level tables and arrays of tables, everything below inline."""
    head, body = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            body.append(f"[{k}]")
            body += [f"{kk} = {_toml(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                body.append(f"[[{k}]]")
                body += [f"{kk} = {_toml(vv)}" for kk, vv in item.items()]
        else:
            head.append(f"{k} = {_toml(v)}")
    return "\n".join(head + body)


def test_dump_round_trips_the_shipped_scene():
    assert tomllib.loads(_dump(SCENE_D)) == SCENE_D


@FAST
@given(path=st.sampled_from(LEAVES), value=st.one_of(BAD, st.just(_DELETE)))
def test_scene_spec_field_mutations(path, value):
    d = copy.deepcopy(SCENE_D)
    _set(d, path, value)
    try:
        text = _dump(d)
        tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, TypeError):
        return  # not expressible as TOML
    try:
        spec.parse(text, path="fuzz.toml", base=ROOT / "models" / "nebulae")
    except spec.SpecError as e:
        assert "fuzz.toml" in str(e)


@FAST
@given(extra=st.text(alphabet="abcxyz_", min_size=1, max_size=6))
def test_scene_spec_unknown_keys_named(extra):
    d = copy.deepcopy(SCENE_D)
    d["camera"]["zz_" + extra] = 1
    with pytest.raises(spec.SpecError, match="zz_" + extra):
        spec.parse(_dump(d), path="fuzz.toml", base=ROOT / "models" / "nebulae")


@FAST
@given(junk=st.binary(max_size=300))
def test_scene_spec_random_bytes(junk):
    try:
        text = junk.decode("utf-8")
    except UnicodeDecodeError:
        return
    try:
        spec.parse(text, path="fuzz.toml")
    except spec.SpecError:
        pass


@FAST
@given(junk=st.binary(max_size=2000), keep_magic=st.booleans())
def test_exr_reader_random_bytes(tmp_path, junk, keep_magic):
    f = tmp_path / "x.exr"
    f.write_bytes((b"\x76\x2f\x31\x01" if keep_magic else b"") + junk)
    with pytest.raises((ValueError, OSError)) as e:
        read_exr(f)
    assert str(f) in str(e.value) or "EXR" in str(e.value) or "exr" in str(e.value)


ARGV = st.lists(st.sampled_from(["-o", "--spp", "0", "-3", "x", "--preview", "--x64",
                                 "--resume", "--checkpoint", "--devices", "zero", "99",
                                 "nonexistent.toml", "--bogus", ""]), max_size=6)


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=ARGV, cmd=st.sampled_from(["render", "planeparallel", "dehaze", "fit", "sample"]))
def test_cli_random_arguments(tmp_path, capsys, argv, cmd):
    """Random argument lists: exit code 2 (usage/named error), never a traceback; nothing
    written into the output directory."""
    import os

    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        try:
            rc = cli_main([cmd, *argv])
        except SystemExit as e:  # argparse usage errors
            rc = e.code
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert rc != 0 or "-o" in argv
    if rc != 0:
        assert not [p for p in tmp_path.iterdir() if p.name not in (".hypothesis",)]


@FAST
@given(path=st.sampled_from(["params.radius.bounds", "params.radius.init", "model.type",
                             "model.height", "data.synthetic.sigma", "noise.model",
                             "params.zz_unknown"]), value=BAD)
def test_inference_spec_mutations(tmp_path, path, value):
    from pmastro.nebula._spec import SpecError as NebulaSpecError
    from pmastro.nebula._spec import load

    d = tomllib.loads((ROOT / "inference" / "synthetic_shell.toml").read_text())
    keys = path.split(".")
    node = d
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    try:
        text = _dump(d)
        tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, TypeError):
        return
    f = tmp_path / "p.toml"
    f.write_text(text)
    try:
        prob = load(f)
    except NebulaSpecError as e:
        assert "p.toml" in str(e)
        return
    assert np.all(np.isfinite(np.asarray(prob.data)))


def _small_geotiff(path):
    from pmastro.dehaze._io import write_geotiff

    data = np.random.default_rng(0).random((3, 24, 20)).astype(np.float32)
    write_geotiff(path, data, description="fuzz")
    return path.read_bytes()


def _small_fits(path):
    from astropy.io import fits

    fits.PrimaryHDU(np.random.default_rng(0).random((16, 12))).writeto(path, overwrite=True)
    return path.read_bytes()


def _mutate(good, cut, flips):
    b = bytearray(good[: max(1, int(cut * len(good)))])
    for pos, val in flips:
        if b:
            b[int(pos * (len(b) - 1))] = val
    return bytes(b)


MUTATION = dict(cut=st.floats(0.0, 1.0), flips=st.lists(
    st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=8))


@FAST
@given(**MUTATION)
def test_geotiff_reader_truncated_or_corrupted(tmp_path, cut, flips):
    # a valid GeoTIFF, cut short and with bytes overwritten: either it still reads (then the
    # array is 3-D numbers) or a ValueError names the file; never another exception or a hang
    from pmastro.dehaze._io import read_geotiff

    good = _small_geotiff(tmp_path / "good.tif")
    f = tmp_path / "x.tif"
    f.write_bytes(_mutate(good, cut, flips))
    try:
        data, *_ = read_geotiff(f)
    except ValueError as e:
        assert str(f) in str(e)
    else:
        assert data.ndim == 3


@FAST
@given(junk=st.binary(max_size=600), magic=st.sampled_from([b"", b"II*\x00", b"MM\x00*"]))
def test_geotiff_reader_random_bytes(tmp_path, junk, magic):
    from pmastro.dehaze._io import read_geotiff

    f = tmp_path / "x.tif"
    f.write_bytes(magic + junk)
    with pytest.raises(ValueError, match="not a readable"):
        read_geotiff(f)


@FAST
@given(**MUTATION)
def test_fits_reader_truncated_or_corrupted(tmp_path, cut, flips):
    from pmastro.nebula._spec import read_fits

    good = _small_fits(tmp_path / "good.fits")
    f = tmp_path / "x.fits"
    f.write_bytes(_mutate(good, cut, flips))
    try:
        data, _ = read_fits(f)
    except ValueError as e:
        assert str(f) in str(e)
    else:
        assert data.dtype == np.float64
