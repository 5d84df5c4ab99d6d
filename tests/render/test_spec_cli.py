"""Specs and the ``pmastro render`` command."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pmastro import spec
from pmastro.cli import main as cli_main
from pmastro.io import read_spectral_exr

ROOT = Path(__file__).parents[2]
MODELS = sorted(p for p in (ROOT / "models").glob("*/*.toml") if p.parent.name != "sensors")

MINI = """
[scene]
wavelengths_nm = [450.0, 650.0]
[[media]]
type = "homogeneous"
sigma_t = [1.0, 0.5]
albedo = 0.9
phase = { type = "hg", g = 0.3 }
bounds = [[-1, -1, -1], [1, 1, 1]]
[[lights]]
type = "point"
position = [0.0, 0.0, 0.0]
intensity = 1.0
[camera]
type = "perspective"
origin = [0.0, 0.0, 4.0]
target = [0.0, 0.0, 0.0]
width = 8
height = 6
[render]
spp = 1
steps = 16
"""


@pytest.mark.parametrize("path", MODELS, ids=[p.stem for p in MODELS])
def test_shipped_models_parse(path):
    job = spec.load(path)
    assert job.camera.width > 0 and job.scene.n_wavelengths >= 1


def test_render_cli_writes_exr_png_and_npy(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(MINI)
    assert cli_main(["render", str(f), "-o", str(tmp_path / "out"), "--preview",
                     "--no-progress"]) == 0
    img, wl, rgb, meta = read_spectral_exr(tmp_path / "out.exr")
    assert img.shape == (6, 8, 2) and rgb.shape == (6, 8, 3)
    np.testing.assert_allclose(wl, [450.0, 650.0])
    assert meta["pmastro_method"] == "single-scattering"
    assert (tmp_path / "out.png").exists()
    assert cli_main(["render", str(f), "-o", str(tmp_path / "o.npy"), "--no-progress"]) == 0
    arr = np.load(tmp_path / "o.npy")
    assert arr.dtype == np.float32 and arr.shape == (6, 8, 2)
    np.testing.assert_allclose(arr, img, rtol=1e-6)


CAM = "[camera]\ntype='perspective'\norigin=[0,0,4]\ntarget=[0,0,0]\n"
BAD = [
    ("[camera]\ntype='perspective'\norigin=[0,0,4]\ntarget=[0,0,0]\nfoo=1\n",
     r"camera\.foo: unknown key"),
    ("[scene]\nwavelengths_nm=[-5.0]\n[camera]\ntype='perspective'\norigin=[0,0,4]\ntarget=[0,0,0]\n",
     r"scene\.wavelengths_nm"),
    ("[[media]]\ntype='grid'\ndensity='missing.npy'\nbounds=[[-1,-1,-1],[1,1,1]]\nsigma_t=1.0\n"
     + CAM, r"media\[0\]\.density: file not found"),
    ("[[media]]\ntype='homogeneous'\nsigma_t=-1.0\n[camera]\ntype='perspective'\norigin=[0,0,4]\n"
     "target=[0,0,0]\n", r"media\[0\]: Homogeneous\.sigma_t=-1\.0"),
    ("[[media]]\ntype='homogeneous'\nsigma_t=1.0\nalbedo=0.5\nphase={type='hg', g=1.5}\n" + CAM,
     r"media\[0\]\.phase: HenyeyGreenstein\.g"),
    ("[camera]\ntype='pinhole'\n", r"camera\.type: unknown camera type 'pinhole'"),
    ("[camera]\ntype='perspective'\norigin=[0,0,4]\ntarget=[0,0,0]\n[render]\nmethod='magic'\n",
     r"render\.method: unknown method 'magic'"),
    ("[camera]\ntype='perspective'\norigin=[0,0,4]\ntarget=[0,0,0]\n[render]\nspp=0\n",
     r"render\.spp: 0 must be an integer >= 1"),
    ("[[media]]\ntype='homogeneous'\nsigma_t=1.0\n[camera]\ntype='perspective'\norigin=[0,0,4]\n"
     "target=[0,0,0]\n[render]\nmethod='single-scattering'\n", r"render\.method: SingleScattering"),
    (CAM + "[render]\nmethod='path-tracing'\nnee='edge'\n",
     r"render\.nee: PathTracer\.nee='edge' is not allowed"),
    (CAM + "[render]\nnee='segment'\n",
     r"render\.nee: is only used with method = \"path-tracing\""),
    ("this is = not toml [", r"not valid TOML"),
    ("[render]\nspp=1\n", r"camera: missing"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_malformed_specs_name_file_key_problem(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(spec.SpecError, match=match) as e:
        spec.load(f)
    assert str(f) in str(e.value)


def test_cli_bad_spec_exits_2_without_traceback_and_writes_nothing(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[camera]\ntype='pinhole'\n")
    out = tmp_path / "o.exr"
    r = subprocess.run([sys.executable, "-m", "pmastro", "render", str(f), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "camera.type" in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [f]


# 64 passes of 48 x 32 pixels x 8 samples: long enough (seconds) for the kill to land mid-run
PT_SPEC = MINI.replace("width = 8\nheight = 6", "width = 48\nheight = 32").replace(
    "spp = 1\nsteps = 16", 'method = "path-tracing"\nspp = 512\npasses = 64\nseed = 3')


def _passes_done(path):
    try:
        with np.load(path) as z:
            return int(z["passes_done"])
    except (OSError, ValueError, KeyError, EOFError):
        return 0


def _run_until_pass(args, ckpt, sig, at_least):
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "pmastro", "render", *args], text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while p.poll() is None and _passes_done(ckpt) < at_least and time.monotonic() - t0 < 300:
        time.sleep(0.02)
    done = _passes_done(ckpt)
    p.send_signal(getattr(signal, sig))
    out, err = p.communicate(timeout=120)
    return p.returncode, done, err


@pytest.mark.slow  # ~43 s; moved 2026-12-19 to keep the default run under 15 min on 2 cores
def test_render_kill_and_resume_equals_uninterrupted(tmp_path):
    """SIGTERM (clean stop) and SIGKILL (a crash) mid-render, then --resume: the image equals an
    uninterrupted render with the same seed, bit for bit (no lost or repeated pass)."""
    f = tmp_path / "pt.toml"
    f.write_text(PT_SPEC)
    full = tmp_path / "full.npy"  # the uninterrupted run, as a user runs it (float32)
    r = subprocess.run([sys.executable, "-m", "pmastro", "render", str(f), "-o", str(full),
                        "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ck = tmp_path / "run.ckpt.npz"
    part = tmp_path / "part.npy"
    base = [str(f), "-o", str(part), "--no-progress", "--checkpoint", str(ck)]
    rc, done, err = _run_until_pass(base, ck, "SIGTERM", 1)
    assert 1 <= done < 64, (done, err)
    assert rc == 130 and "--resume" in err and "Traceback" not in err, (rc, err)
    assert not part.exists()
    rc, done2, err = _run_until_pass(base + ["--resume"], ck, "SIGKILL", done + 1)
    assert rc == -9 and done < done2 < 64, (rc, done, done2, err)
    assert not part.exists()
    # refuses to silently restart over an existing checkpoint
    assert cli_main(["render", *base]) == 2
    # a checkpoint of another render (here: a float64 render) is refused
    assert cli_main(["render", *base, "--resume", "--x64"]) == 2
    assert not part.exists()
    r = subprocess.run([sys.executable, "-m", "pmastro", "render", *base, "--resume"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(np.load(part), np.load(full))


def test_path_tracing_spec_takes_nee(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(MINI.replace("spp = 1\nsteps = 16", 'method = "path-tracing"\nnee = "segment"'))
    assert spec.load(f).integrator.nee == "segment"
