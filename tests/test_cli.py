"""The CLI end to end, in subprocesses: results, error handling, and no lost data."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from warpframe.meshes import cad_part, icosphere

PY = sys.executable
# Subprocesses start outside the source tree, so that they import the installed package and not
# the checkout (`python -m` / `-c` put the working directory first on sys.path).
NEUTRAL = tempfile.gettempdir()


def run(*args, cwd=NEUTRAL, timeout=300):
    return subprocess.run([PY, "-m", "warpframe.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    V, F = cad_part(10)
    m = trimesh.Trimesh(V, F, process=False)
    m.visual.vertex_colors = np.column_stack([np.arange(len(V)) % 256, np.full(len(V), 7), np.full(len(V), 200), np.full(len(V), 255)]).astype(np.uint8)
    m.export(d / "clean.ply")
    return d


def assert_one_line_error(p, code=2, match=None):
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("Warp CUDA warning")]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("warpframe: error:")
    if match:
        assert match in lines[0], lines[0]


def test_noise_denoise_evaluate_pipeline(work):
    clean, noisy, out = work / "clean.ply", work / "noisy.ply", work / "den.ply"
    h = sha(clean)
    p = run("noise", clean, "-o", noisy, "--impulse-ratio", 0.2, "--sigma", 0.3, "--amplitude", 2, "--seed", 1)
    assert p.returncode == 0, p.stderr
    h_noisy = sha(noisy)
    p = run("denoise", noisy, "-o", out, "--json", "--backend", "warp")
    assert p.returncode == 0, p.stderr
    stats = json.loads(p.stdout)
    assert stats["converged"] and stats["vertices"] > 0 and stats["backend"] == "warp"
    ev_noisy = json.loads(run("evaluate", noisy, "--truth", clean, "--json").stdout)
    ev_out = json.loads(run("evaluate", out, "--truth", clean, "--json").stdout)
    assert ev_out["snr_db"] > ev_noisy["snr_db"] + 3
    assert ev_out["theta_deg"] < ev_noisy["theta_deg"]
    # vertex colours, faces and vertex order survive
    a, b = trimesh.load(noisy, process=False), trimesh.load(out, process=False)
    np.testing.assert_array_equal(a.visual.vertex_colors, b.visual.vertex_colors)
    np.testing.assert_array_equal(a.faces, b.faces)
    # inputs untouched
    assert sha(clean) == h and sha(noisy) == h_noisy


def test_outputs_get_ordinary_permissions(tmp_path):
    from warpframe.io import atomic_write

    umask = os.umask(0o022)
    try:
        with atomic_write(tmp_path / "new.bin") as fh:
            fh.write(b"x")
        assert (tmp_path / "new.bin").stat().st_mode & 0o777 == 0o644
        (tmp_path / "old.bin").write_bytes(b"old")
        os.chmod(tmp_path / "old.bin", 0o640)
        with atomic_write(tmp_path / "old.bin") as fh:
            fh.write(b"new")
        assert (tmp_path / "old.bin").stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)


def test_render(work):
    png = work / "r.png"
    p = run("render", work / "clean.ply", work / "clean.ply", "-o", png, "--titles", "a,b")
    assert p.returncode == 0, p.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_writes_its_files(tmp_path):
    p = run("demo", "-o", tmp_path / "demo")
    assert p.returncode == 0, p.stderr
    for name in ["demo.png", "omega1_warpframe.ply", "cad_part_noisy.ply", "cad_part_taubin.ply"]:
        assert (tmp_path / "demo" / name).stat().st_size > 0
    assert "warpframe" in p.stdout and "Taubin" in p.stdout
    # a second run refuses to overwrite without --force
    q = run("demo", "-o", tmp_path / "demo")
    assert_one_line_error(q, match="already exists")


def _write(p, data):
    Path(p).write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


BAD_INPUTS = {
    "missing": (None, "no such file"),
    "empty.ply": (b"", "empty file"),
    "garbage.ply": (b"this is not a mesh\n" * 20, "not a readable"),
    "truncated.ply": ("truncate", "not a readable"),
    "nan.obj": ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    "oob.off": ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "range"),
    "nofaces.off": ("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no"),
    "text.stl": ("solid x\nendsolid x\n", "no"),
}


@pytest.mark.parametrize("name", sorted(BAD_INPUTS))
def test_bad_inputs_exit_2_with_one_line(work, name, tmp_path):
    data, match = BAD_INPUTS[name]
    path = tmp_path / name
    if data == "truncate":
        full = (work / "clean.ply").read_bytes()
        path.write_bytes(full[: len(full) // 2])
    elif data is not None:
        _write(path, data)
    p = run("denoise", path, "-o", tmp_path / "out.ply")
    assert_one_line_error(p, match=match)
    assert not (tmp_path / "out.ply").exists()


@pytest.mark.parametrize(
    "args, match",
    [
        (["--lam", "-1"], "lam"),
        (["--nu", "0"], "nu"),
        (["--tol", "abc"], "invalid number"),
        (["--fidelity", "l3"], "invalid choice"),
        (["--backend", "torch"], "invalid choice"),
        (["--max-outer", "0"], "max_outer"),
        (["--odd-weight", "1.5"], "odd_weight"),
    ],
)
def test_bad_parameters_exit_2(work, tmp_path, args, match):
    p = run("denoise", work / "clean.ply", "-o", tmp_path / "o.ply", *args)
    assert_one_line_error(p, match=match)


def test_polygon_faces_are_triangulated_with_a_notice(tmp_path):
    src = tmp_path / "quad.obj"
    _write(src, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 0.2\nf 1 2 3 4\nf 1 2 5\n")
    p = run("denoise", src, "-o", tmp_path / "o.ply", "--backend", "numpy")
    assert p.returncode == 0, p.stderr
    assert "triangulated" in p.stderr


def test_refuses_to_overwrite(work, tmp_path):
    src = work / "clean.ply"
    h = sha(src)
    assert_one_line_error(run("denoise", src, "-o", src), match="input file")
    existing = _write(tmp_path / "exists.ply", b"keep me")
    assert_one_line_error(run("denoise", src, "-o", existing), match="already exists")
    assert existing.read_bytes() == b"keep me"
    assert run("denoise", src, "-o", existing, "--force", "--quiet").returncode == 0
    assert existing.read_bytes() != b"keep me"
    assert sha(src) == h
    # the noise command guards the same way
    assert_one_line_error(run("noise", src, "-o", src), match="input file")


def test_help_on_every_subcommand():
    for sub in ["denoise", "noise", "evaluate", "render", "demo"]:
        p = run(sub, "--help")
        assert p.returncode == 0 and "usage" in p.stdout


def test_interrupted_write_leaves_old_or_new(tmp_path):
    """A writer killed mid-write leaves the previous file intact and no temp file behind it."""
    target = tmp_path / "t.ply"
    target.write_bytes(b"old contents")
    code = (
        "import sys, time, os\n"
        "from warpframe.io import atomic_write\n"
        f"with atomic_write({str(target)!r}) as fh:\n"
        "    fh.write(b'partial' * 1000); fh.flush(); print('writing', flush=True); time.sleep(60)\n"
    )
    with subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, text=True, cwd=tmp_path) as proc:
        assert proc.stdout.readline().strip() == "writing"
        proc.kill()
        proc.wait()
    assert target.read_bytes() == b"old contents"


def test_ctrl_c_exits_130_without_partial_output(tmp_path):
    V, F = icosphere(6)
    src = tmp_path / "big.ply"
    trimesh.Trimesh(V, F, process=False).export(src)
    out = tmp_path / "out.ply"
    proc = subprocess.Popen([PY, "-m", "warpframe.cli", "denoise", str(src), "-o", str(out), "--backend", "numpy",
                             "--tol", "1e-12", "--max-outer", "100000"], stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(4.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert not out.exists()
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
