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

import warpframe as wf
from warpframe.meshes import box, cad_part, icosphere, tri_grid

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
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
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
    "collapsed.off": ("OFF\n4 2 0\n0 0 0\n0 0 0\n0 0 0\n1 0 0\n3 0 1 2\n3 0 1 3\n", "collapsed.off: Every triangle"),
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


# ------------------------------------------------------------------ reported by hostile new users


def _strict_json(text):
    """json.loads that refuses the non-standard Infinity, -Infinity and NaN."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(
    "args, match",
    [
        (["--mu", "nan"], "'mu'"),
        (["--mu", "inf"], "'mu'"),
        (["--sigma", "1e308"], "'sigma'"),
        (["--amplitude", "1e308"], "'amplitude'"),
        (["--sigma", "nan"], "'sigma'"),
        (["--seed", "-1"], "--seed"),
        (["--seed", "abc"], "--seed"),
    ],
)
def test_noise_refuses_levels_that_give_no_finite_mesh(work, tmp_path, args, match):
    out = tmp_path / "n.ply"
    p = run("noise", work / "clean.ply", "-o", out, *args)
    assert_one_line_error(p, match=match)
    assert not out.exists()


def _sigint_default():
    # the child of a terminal: SIGINT's default action, whatever this runner has (a test run
    # started by `command &` in a script inherits SIGINT ignored, and so would the child)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sigint_ignored():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("delay", [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.3, 1.6, 2.0])
def test_ctrl_c_at_any_moment_exits_130_with_one_line(tmp_path, delay):
    """Early interrupts land in imports (trimesh swallows a KeyboardInterrupt raised inside its
    optional imports: the run went on and wrote its output) or in set-up (Warp, OpenCL); each one
    must exit 130 with one line and no output. The solve is long enough to be running at 2 s (a
    noisy mesh: a clean one reaches even a 1e-12 gap within a second); the delays past 1 s find
    the same windows on a loaded machine, where start-up takes longer."""
    V, F = icosphere(5)
    V = wf.add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.2, amplitude=1.0, seed=0)[0]
    src = tmp_path / "m.ply"
    trimesh.Trimesh(V, F, process=False).export(src)
    out = tmp_path / "out.ply"
    proc = subprocess.Popen([PY, "-m", "warpframe.cli", "denoise", str(src), "-o", str(out), "--tol", "1e-12",
                             "--max-outer", "100000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=NEUTRAL,
                            preexec_fn=_sigint_default)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"SIGINT at {delay} s was swallowed: the run was still going 90 s later")
    if proc.returncode == 1 and "Fatal Python error: init_import_site" in err:
        # the interpreter's own start-up: `site` (the virtual environment's .pth files) was still
        # importing, and Python exits 1 with a fatal error there, before any of our code ran
        pytest.xfail(f"SIGINT at {delay} s landed in Python's start-up (site), before warpframe was imported")
    if proc.returncode == -signal.SIGINT and "Traceback" in err and ", in main" not in err:
        # Python's own KeyboardInterrupt before warpframe.cli.main ran: in the interpreter's
        # start-up, in `import warpframe` (the package __init__, which `-m` and the console script
        # run first and which imports NumPy and SciPy), or in cli.py's own standard-library
        # imports: out of the CLI's reach.
        where = ("`import warpframe`" if "warpframe/__init__.py" in err
                 else "cli.py's imports" if "warpframe/cli.py" in err else "start-up or runpy")
        pytest.xfail(f"SIGINT at {delay} s landed in {where}, before warpframe.cli.main ran")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 130, err
    assert lines == ["warpframe: interrupted"], err
    assert not out.exists()
    assert not [q for q in os.listdir(tmp_path) if q.endswith(".tmp")]


def test_a_run_started_with_sigint_ignored_ignores_it(tmp_path):
    # `warpframe denoise ... &` in a script, or under nohup: Ctrl-C on the script is not for it.
    # The interrupts land in start-up, in the imports and in the solve; the run writes its output.
    src = tmp_path / "m.ply"
    trimesh.Trimesh(*cad_part(8), process=False).export(src)
    out = tmp_path / "out.ply"
    proc = subprocess.Popen([PY, "-m", "warpframe.cli", "denoise", str(src), "-o", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=NEUTRAL,
                            preexec_fn=_sigint_ignored)
    for _ in range(40):
        time.sleep(0.05)
        if proc.poll() is not None:
            break
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0 and err == "", err
    assert out.exists()


@pytest.mark.parametrize("args", [[], ["--backend", "warp"]])
def test_warp_is_quiet_without_cuda(work, tmp_path, args):
    # on a machine without the CUDA driver Warp's native library prints a warning at wp.init();
    # asking for a CUDA device that is not there is still one line
    p = run("denoise", work / "clean.ply", "-o", tmp_path / "o.ply", "--quiet", *args)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    p = run("denoise", work / "clean.ply", "-o", tmp_path / "o2.ply", "--backend", "warp", "--device", "cuda:7")
    assert_one_line_error(p, match="cuda:7")
    assert_one_line_error(run("denoise", tmp_path / "missing.ply", "-o", tmp_path / "o3.ply"), match="no such file")


def _opencl_available():
    try:
        from warpframe.backends import opencl as ob

        return ob.available()
    except Exception:  # noqa: BLE001
        return False


@pytest.mark.skipif(not _opencl_available(), reason="no OpenCL platform")
@pytest.mark.parametrize("backend", ["opencl", "auto"])
@pytest.mark.parametrize("spec", ["garbage", "9", "0:garbage"])
def test_bad_pyopencl_ctx_is_one_line_naming_it(work, tmp_path, spec, backend):
    env = dict(os.environ, PYOPENCL_CTX=spec)
    p = subprocess.run([PY, "-m", "warpframe.cli", "denoise", str(work / "clean.ply"), "-o", str(tmp_path / "o.ply"),
                        "--backend", backend], capture_output=True, text=True, cwd=NEUTRAL, env=env, timeout=300)
    if backend == "auto" and p.returncode == 0:
        pytest.skip("backend 'auto' chose Warp (CUDA), which does not read PYOPENCL_CTX")
    assert_one_line_error(p, match="PYOPENCL_CTX")
    assert not (tmp_path / "o.ply").exists()


@pytest.mark.parametrize("args, match", [(["--lam", "1e308"], "'lam'"), (["--nu", "1e308"], "'nu'"),
                                         (["--lam", "1e31"], "1e+30"), (["--nu", "1e-40"], "'nu'")])
def test_weights_beyond_the_working_precision_are_refused(work, tmp_path, args, match):
    p = run("denoise", work / "clean.ply", "-o", tmp_path / "o.ply", *args)
    assert_one_line_error(p, match=match)
    assert not (tmp_path / "o.ply").exists()


def test_weights_beyond_the_working_precision_api():
    import warpframe as wf
    from warpframe.options import WEIGHT_RANGE

    V, F = icosphere(1)
    for kw in ({"lam": 1e308}, {"nu": 1e308}, {"lam": WEIGHT_RANGE[1] * 10}, {"nu": WEIGHT_RANGE[0] / 10}):
        name = next(iter(kw))
        with pytest.raises(ValueError, match=f"'{name}'"):
            wf.denoise(V, F, **kw)
        with pytest.raises(ValueError, match=f"'{name}'"):
            wf.Options(**kw).resolve()
    # the limits themselves are accepted
    wf.Options(lam=WEIGHT_RANGE[1], nu=WEIGHT_RANGE[0]).resolve()


def test_json_output_is_strict_json(work):
    p = run("evaluate", work / "clean.ply", "--truth", work / "clean.ply", "--json")
    assert p.returncode == 0, p.stderr
    stats = _strict_json(p.stdout)
    assert stats["snr_db"] is None and stats["vertex_rms"] == 0.0  # identical meshes: infinite SNR


def test_json_text_helper():
    from warpframe.io import json_text

    obj = {"a": float("inf"), "b": [float("nan"), -float("inf"), 1.5], "c": np.float32(2.0), "d": np.arange(2),
           "e": np.bool_(True), "f": {"g": np.float64("inf")}, "h": Path("x/y")}
    assert _strict_json(json_text(obj)) == {"a": None, "b": [None, None, 1.5], "c": 2.0, "d": [0, 1], "e": True,
                                            "f": {"g": None}, "h": "x/y"}


def test_argparse_errors_have_one_prefix():
    for args in (["denoise"], [], ["noise", "x.ply"], ["denoise", "a.ply", "-o", "b.ply", "--polish", "x"]):
        p = run(*args)
        assert_one_line_error(p)
        assert "error: warpframe" not in p.stderr and p.stderr.count("warpframe") <= 2, p.stderr
        assert "--help" in p.stderr


def test_uint64_face_index_is_out_of_range_not_negative():
    from warpframe.topology import validate_faces

    F = np.array([[0, 1, 2], [0, 2, np.iinfo(np.uint64).max]], dtype=np.uint64)
    with pytest.raises(ValueError, match="out of range") as info:
        validate_faces(F, 3)
    assert "negative" not in str(info.value) and str(np.iinfo(np.uint64).max) in str(info.value)
    assert validate_faces(np.array([[0, 1, 2]], dtype=np.uint64), 3).dtype == np.int64


@pytest.mark.parametrize("n", [2.5, 3.0, "3", True])
def test_frame_refuses_a_non_integer_vertex_count(n):
    import warpframe as wf

    with pytest.raises(TypeError, match="n_vertices"):
        wf.Frame(np.array([[0, 1, 2]]), n)
    assert wf.Frame(np.array([[0, 1, 2]]), np.int32(3)).topology.n_vertices == 3


def test_third_party_warnings_stay_off_stderr(tmp_path):
    # trimesh logs a warning with a traceback for a PLY whose texture file is missing
    tex = _write(tmp_path / "tex.ply", "ply\nformat ascii 1.0\ncomment TextureFile missing.png\nelement vertex 4\n"
                 "property float x\nproperty float y\nproperty float z\nelement face 4\n"
                 "property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
                 "3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 3\n")
    p = run("evaluate", tex, "--truth", tex)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    # NumPy overflows (RuntimeWarning) in the metrics of huge coordinates
    a = _write(tmp_path / "a.obj", "v 0 0 0\nv 1e200 0 0\nv 0 1e200 0\nv 0 0 1e200\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    b = _write(tmp_path / "b.obj", "v 0 0 0\nv 1.1e200 0 0\nv 0 1e200 0\nv 0 0 1e200\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    p = run("evaluate", b, "--truth", a, "--json")
    assert p.returncode == 0 and p.stderr == "", p.stderr
    _strict_json(p.stdout)
    # matplotlib logs two warnings when MPLCONFIGDIR is not a usable folder
    notadir = _write(tmp_path / "notadir", b"")
    env = dict(os.environ, MPLCONFIGDIR=str(notadir))
    p = subprocess.run([PY, "-m", "warpframe.cli", "render", str(tex), "-o", str(tmp_path / "r.png")],
                       capture_output=True, text=True, cwd=NEUTRAL, env=env, timeout=300)
    assert p.returncode == 0 and p.stderr == "", p.stderr


def test_quiet_libraries_covers_distributed_and_restores(capfd):
    import logging
    import warnings

    from warpframe import cli

    env_before = {k: os.environ.get(k) for k in cli._QUIET_ENV}
    with cli._quiet_libraries():
        logging.getLogger("distributed.worker").warning("a distributed warning")
        logging.getLogger("distributed.client").error("a distributed error")
        logging.getLogger("trimesh").warning("a trimesh warning")
        warnings.warn("a library warning", UserWarning)
        np.float32(1e39)  # NumPy: overflow in cast
        # Dask workers are other processes: they read the same settings from the environment
        assert os.environ["PYTHONWARNINGS"] == "ignore" or env_before["PYTHONWARNINGS"] is not None
        assert "'distributed': 'critical'" in os.environ["DASK_DISTRIBUTED__LOGGING"] or env_before["DASK_DISTRIBUTED__LOGGING"]
    assert capfd.readouterr().err == ""
    assert {k: os.environ.get(k) for k in cli._QUIET_ENV} == env_before


def test_native_stderr_is_held_and_the_cli_lines_pass():
    """A native library's write to file descriptor 2 (PoCL's compiler printed "1 error generated."
    when Ctrl-C interrupted it) is dropped; the CLI's own lines still reach stderr, and descriptor 2
    is restored afterwards."""
    code = ("import os, sys\n"
            "from warpframe import cli\n"
            "with cli._native_stderr_held():\n"
            "    os.write(2, b'native noise\\n')\n"
            "    print('warpframe: own line', file=sys.stderr)\n"
            "os.write(2, b'after\\n')\n")
    env = {k: v for k, v in os.environ.items() if k != "WARPFRAME_VERBOSE"}
    p = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=NEUTRAL, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr == "warpframe: own line\nafter\n"
    p = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=NEUTRAL, timeout=120,
                       env=dict(env, WARPFRAME_VERBOSE="1"))
    assert p.stderr == "native noise\nwarpframe: own line\nafter\n"


def test_bench_quick_prints_tables_not_dicts(tmp_path):
    from warpframe.benchmark import run as bench_run

    lines = []
    result = bench_run(tmp_path, quick=True, echo=lines.append)
    assert lines and not [ln for ln in lines if "{" in ln or "}" in ln], lines
    # one line per throughput record, each naming its backend and mesh
    for r in result["records"]:
        assert sum(f"{r['backend']}/{r['device']}" in ln and r["mesh"] in ln for ln in lines) == 1, (r, lines)
    assert result["compile"] == {} and result["schedules"] == []  # skipped in a quick run
    assert (tmp_path / "throughput_quick.md").stat().st_size > 0 and (tmp_path / "throughput_quick.png").exists()


def _subparsers(parser):
    (action,) = [a for a in parser._actions if a.dest == "command"]
    return action.choices


def test_every_option_has_help_and_every_command_a_description():
    from warpframe.cli import build_parser

    parser = build_parser()
    subs = _subparsers(parser)
    checked = {"warpframe": parser, **subs}
    missing = [f"{name} {a.dest}" for name, p in checked.items() for a in p._actions if not a.help]
    assert not missing, missing
    for name, sub in subs.items():
        assert sub.description, name
    # and every command has a one-line summary in `warpframe --help`
    (action,) = [a for a in parser._actions if a.dest == "command"]
    assert {a.dest for a in action._choices_actions if a.help} == set(subs)


def test_version():
    import warpframe

    p = run("--version")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"warpframe {warpframe.__version__}"


def test_unconverged_run_says_so_in_one_line_and_json_counts_operators(work, tmp_path):
    noisy = tmp_path / "noisy.ply"
    assert run("noise", work / "clean.ply", "-o", noisy, "--seed", "1").returncode == 0
    # (at strength 1: the whiteness guard, which would judge the unconverged result, stays out of it)
    p = run("denoise", noisy, "-o", tmp_path / "a.ply", "--max-outer", "2", "--backend", "numpy", "--strength", "1")
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert "not converged after 2 outer iterations" in lines[0] and "--max-outer" in lines[0]
    assert all("of the output fold" in ln for ln in lines[1:])  # the only other line: a fold notice
    # "l1" stops on ALM's residual, which --tol does not set: the line must not advise it
    p = run("denoise", noisy, "-o", tmp_path / "c.ply", "--max-outer", "2", "--backend", "numpy", "--fidelity", "l1")
    assert p.returncode == 0, p.stderr
    first, *rest = p.stderr.splitlines()
    assert "the rule of --fidelity l1" in first and "--tol" not in first
    assert all("of the output fold" in ln for ln in rest)
    p = run("denoise", noisy, "-o", tmp_path / "b.ply", "--backend", "numpy", "--json")
    stats = _strict_json(p.stdout)
    assert stats["converged"] and stats["schedule"] == "primal-dual"
    assert all("of the output fold" in ln for ln in p.stderr.splitlines())  # no line but a fold notice
    # one pair per iteration (10 per outer iteration); the gap check is part of the last one
    assert stats["operator_applications"] == 10 * stats["outer_iterations"]
    assert 0 < stats["final_gap"] <= stats["tol"] == 1e-4


def test_runs_with_stderr_closed(tmp_path):
    """A cron job or a daemon may start the CLI with no descriptor 2 (``2>&-``): Python then has
    no sys.stderr, and the run must still denoise and write its output."""
    V, F = icosphere(2)
    src, out = tmp_path / "m.ply", tmp_path / "out.ply"
    trimesh.Trimesh(V, F, process=False).export(src)
    p = subprocess.run(["bash", "-c", f'"{PY}" -m warpframe.cli denoise "{src}" -o "{out}" 2>&-'],
                       capture_output=True, text=True, cwd=NEUTRAL, timeout=300)
    assert p.returncode == 0, p.stdout
    assert out.exists() and "converged" in p.stdout


def test_folds_get_a_notice_and_unfold_removes_them(tmp_path):
    from warpframe.meshes import tri_grid

    V, F = tri_grid(30, 30)
    V = V * np.array([10.0, 1.0, 1.0])  # slivers, which fold under strong noise
    V[:, 2] += 0.02 * np.sin(0.3 * V[:, 0])
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.3, amplitude=1.5, seed=1)
    src = tmp_path / "slivers.ply"
    trimesh.Trimesh(noisy, F, process=False).export(src)
    p = subprocess.run([PY, "-m", "warpframe.cli", "denoise", str(src), "-o", str(tmp_path / "a.ply"), "--json"],
                       capture_output=True, text=True, cwd=NEUTRAL, timeout=300)
    assert p.returncode == 0 and json.loads(p.stdout)["new_folds"] > 0
    assert "of the output fold where the input's did not; --unfold removes them" in p.stderr
    p = subprocess.run([PY, "-m", "warpframe.cli", "denoise", str(src), "-o", str(tmp_path / "b.ply"), "--json",
                        "--unfold"], capture_output=True, text=True, cwd=NEUTRAL, timeout=300)
    assert p.returncode == 0 and json.loads(p.stdout)["new_folds"] == 0 and p.stderr == ""


def test_estimate_reports_the_noise_and_denoise_json_carries_it(work, tmp_path):
    clean, noisy = work / "clean.ply", tmp_path / "iso.ply"
    p = run("noise", clean, "-o", noisy, "--direction", "isotropic", "--impulse-ratio", 0, "--sigma", 0.3, "--seed", 2)
    assert p.returncode == 0, p.stderr
    est = json.loads(run("estimate", noisy, "--json").stdout)
    assert est["sigma"] == pytest.approx(0.3, rel=0.2) and est["tangential_share"] > 0.5
    line = run("estimate", noisy)
    assert line.returncode == 0 and "tangential share" in line.stdout
    stats = json.loads(run("denoise", noisy, "-o", tmp_path / "a.ply", "--json").stdout)
    assert stats["auto"] == ["displacement", "lam", "normal_filter", "nu", "polish"]
    assert stats["noise_estimate"]["sigma"] == pytest.approx(est["sigma"])
    fixed = json.loads(run("denoise", noisy, "-o", tmp_path / "b.ply", "--json", "--no-auto").stdout)
    assert fixed["noise_estimate"] is None and fixed["auto"] is False and (fixed["lam"], fixed["nu"]) == (100.0, 6.0)
    assert_one_line_error(run("denoise", noisy, "-o", tmp_path / "c.ply", "--strength", 0), match="strength")
    assert_one_line_error(run("estimate", tmp_path / "missing.ply"), match="missing.ply")


def test_denoise_says_when_the_whiteness_guard_weakened_it(tmp_path):
    # an icosphere with bumps a few edges wide: detail that the estimate takes for noise
    V, F = icosphere(4)
    bumps = np.prod(np.sin(19.0 * V), axis=1)
    V = V * (1.0 + 0.025 * bumps)[:, None]
    noisy = tmp_path / "bumpy.ply"
    trimesh.Trimesh(wf.add_mixed_noise(V, F, impulse_ratio=0, sigma=0.05, amplitude=0, seed=3)[0], F,
                    process=False).export(noisy)
    p = run("denoise", noisy, "-o", tmp_path / "a.ply", "--json")
    stats = json.loads(p.stdout)
    assert p.returncode == 0 and stats["solves"] > 1 and stats["strength"] < 1 and stats["strength_guarded"]
    assert "was not white noise but structure" in p.stderr and f"strength {stats['strength']:g}" in p.stderr
    p = run("denoise", noisy, "-o", tmp_path / "b.ply", "--json", "--strength", 1)
    assert p.returncode == 0 and json.loads(p.stdout)["solves"] == 1 and p.stderr == ""


def test_a_strength_past_the_floor_of_lam_says_it_smooths_no_more(tmp_path):
    """With outliers λ = 30 / strength down to its floor of 10: strength 3 and 100 give the same
    λ, and the CLI says so (a user pushing the knob further saw nothing change, unexplained)."""
    V, F = icosphere(3)
    src = tmp_path / "n.ply"
    trimesh.Trimesh(wf.add_mixed_noise(V, F, impulse_ratio=0.3, sigma=0.2, amplitude=1.0, seed=1)[0], F,
                    process=False).export(src)
    lams = []
    for k, strength in enumerate((1, 3, 100)):
        p = run("denoise", src, "-o", tmp_path / f"{k}.ply", "--json", "--strength", strength, "--backend", "numpy",
                "--max-outer", "3")
        assert p.returncode == 0, p.stderr
        lams.append(json.loads(p.stdout)["lam"])
        assert ("a larger --strength smooths no more" in p.stderr) == (strength > 1), p.stderr
    assert lams[0] > lams[1] == lams[2] == 10.0


def test_a_component_too_small_to_read_is_kept_with_a_notice(tmp_path):
    V, F = box(1)  # 8 vertices: the fixed defaults shrink it to a third of its size
    src = tmp_path / "cube.ply"
    trimesh.Trimesh(np.asarray(V, dtype=np.float64), F, process=False).export(src)
    p = run("denoise", src, "-o", tmp_path / "a.ply", "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["kept_vertices"] == 8
    assert "kept 8 vertices as they were: components too small to read" in p.stderr and "--no-auto" in p.stderr
    assert len(p.stderr.splitlines()) == 1  # the notice, and no Python warning
    kept = trimesh.load(tmp_path / "a.ply", process=False)
    np.testing.assert_array_equal(np.asarray(kept.vertices), np.asarray(V, dtype=np.float64))
    p = run("denoise", src, "-o", tmp_path / "b.ply", "--json", "--no-auto")
    assert p.returncode == 0 and "kept_vertices" not in json.loads(p.stdout) and "too small" not in p.stderr
    p = run("denoise", src, "-o", tmp_path / "c.ply")
    assert p.returncode == 0 and "as they were (no component large enough to read)" in p.stdout
    assert_one_line_error(run("estimate", src), match="every component is too small to read")


def test_estimate_reads_what_denoise_reads(tmp_path):
    V, F = icosphere(3)
    X = wf.add_mixed_noise(V, F, impulse_ratio=0, sigma=0.2, amplitude=0, seed=1)[0]
    cube, Fc = box(1)
    alone, both = tmp_path / "alone.ply", tmp_path / "both.ply"
    trimesh.Trimesh(X, F, process=False).export(alone)
    trimesh.Trimesh(np.vstack([X, np.asarray(cube, dtype=np.float64) + 5.0]), np.vstack([F, Fc + len(X)]),
                    process=False).export(both)
    a, b = run("estimate", alone, "--json"), run("estimate", both, "--json")
    assert a.returncode == 0 and b.returncode == 0 and "8 vertices of smaller ones left out" in b.stderr
    ea, eb = json.loads(a.stdout), json.loads(b.stdout)
    assert eb["left_out_vertices"] == 8 and ea["left_out_vertices"] == 0 and eb["welded_vertices"] == len(X) + 8
    assert eb["sigma"] == pytest.approx(ea["sigma"], rel=1e-12)
    d = json.loads(run("denoise", both, "-o", tmp_path / "o.ply", "--json").stdout)
    assert d["noise_estimate"]["sigma"] == pytest.approx(eb["sigma"], rel=1e-12)
    strip = tmp_path / "strip.ply"
    Vs, Fs = tri_grid(200, 1)
    trimesh.Trimesh(np.asarray(Vs, dtype=np.float64), Fs, process=False).export(strip)
    p = run("estimate", strip)
    assert p.returncode == 0 and "'denoise' takes the fixed defaults, not this estimate" in p.stderr


def test_an_argument_a_command_does_not_take_points_to_that_commands_help(tmp_path):
    assert_one_line_error(run("denoise", tmp_path / "a.ply", "extra", "-o", tmp_path / "b.ply"),
                          match="unrecognized arguments: extra (see 'warpframe denoise --help')")
    assert_one_line_error(run("estimate", tmp_path / "a.ply", "--bogus"),
                          match="unrecognized arguments: --bogus (see 'warpframe estimate --help')")
    assert_one_line_error(run("bogus"), match="invalid choice: 'bogus'")
