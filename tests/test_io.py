"""Mesh files: precision, welded soups and seams, PLY properties, output checks, interrupted writes.

CLI cases run ``python -m warpframe.cli`` in a subprocess started outside the source tree, as
tests/test_cli.py does, so that the installed package (or ``PYTHONPATH``) decides which code runs.
"""

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from warpframe.io import MeshFileError, atomic_write, load_mesh, save_mesh
from warpframe.meshes import icosphere
from warpframe.metrics import snr
from warpframe.noise import add_mixed_noise

PY = sys.executable
NEUTRAL = tempfile.gettempdir()
FAST = ["--backend", "numpy"]


def run(*args, timeout=300):
    return subprocess.run([PY, "-m", "warpframe.cli", *map(str, args)], capture_output=True, text=True, cwd=NEUTRAL,
                          timeout=timeout)


def error_lines(p):
    return [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("Warp CUDA warning")]


def assert_one_line_error(p, match=None):
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    lines = error_lines(p)
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("warpframe: error:"), lines[0]
    if match:
        assert match in lines[0], lines[0]
    return lines[0]


def no_temp_files(folder):
    return not [p for p in os.listdir(folder) if p.endswith(".tmp")]


def noisy_sphere(level=3, seed=1):
    V, F = icosphere(level)
    noisy, _ = add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.3, amplitude=1.5, seed=seed)
    return V, F, noisy


def assert_no_cracks(before, after):
    """Vertices that shared a position in ``before`` still share one in ``after``."""
    before, after = np.asarray(before), np.asarray(after)
    assert before.shape == after.shape
    _, first, inverse = np.unique(before, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    assert len(first) < len(before), "the input has no repeated positions: nothing to check"
    np.testing.assert_array_equal(after, after[first][inverse])


def ply_header(path) -> list[str]:
    lines = []
    with open(path, "rb") as fh:
        for raw in fh:
            line = raw.decode("ascii", errors="replace").strip()
            lines.append(line)
            if line == "end_header":
                return lines
    raise AssertionError(f"{path}: no end_header")


# --------------------------------------------------------------------------- 1. precision


def offset_mesh():
    V, F = icosphere(2)
    rng = np.random.default_rng(0)
    V = V + rng.normal(scale=1e-3, size=V.shape) + np.array([5e6, 4e6, 100.0])
    V[0] = [1e300, -1e-300, 5e-324]  # finite extremes: no overflow to inf, no flush to zero
    return V, F


@pytest.mark.parametrize("ext", ["ply", "obj", "off"])
def test_float64_round_trips_bitwise(tmp_path, ext):
    V, F = offset_mesh()
    out = save_mesh(trimesh.Trimesh(V, F, process=False), tmp_path / f"m.{ext}")
    back = load_mesh(out)
    assert np.all(np.isfinite(back.vertices))
    np.testing.assert_array_equal(back.vertices, V)  # bitwise: -0.0 aside, equality of doubles
    np.testing.assert_array_equal(back.faces, F)
    # and once more from the loaded mesh: the file's own precision is kept
    again = load_mesh(save_mesh(back, tmp_path / f"again.{ext}"))
    np.testing.assert_array_equal(again.vertices, V)


def test_float32_input_stays_float32(tmp_path):
    V, F = icosphere(1)
    src = tmp_path / "f32.ply"
    trimesh.Trimesh(V, F, process=False).export(src)  # trimesh writes float32
    save_mesh(load_mesh(src), tmp_path / "out.ply")
    assert "property float x" in ply_header(tmp_path / "out.ply")


def test_cli_keeps_double_precision(tmp_path):
    """A double-precision scan far from the origin: noise and denoise keep doubles and the result."""
    V, F = icosphere(3)
    off = np.array([5e6, 4e6, 100.0])
    clean = tmp_path / "clean.ply"
    save_mesh(trimesh.Trimesh(V + off, F, process=False), clean)
    assert "property double x" in ply_header(clean)
    noisy, out = tmp_path / "noisy.ply", tmp_path / "den.ply"
    p = run("noise", clean, "-o", noisy, "--impulse-ratio", 0.1, "--sigma", 0.3, "--amplitude", 1.5, "--seed", 1)
    assert p.returncode == 0, p.stderr
    assert "property double x" in ply_header(noisy)
    p = run("denoise", noisy, "-o", out, *FAST)
    assert p.returncode == 0, p.stderr
    assert "property double x" in ply_header(out)
    n, d = load_mesh(noisy).vertices - off, load_mesh(out).vertices - off
    assert snr(n, V) > 20  # the noise is the noise, not float32 rounding of 5e6
    assert snr(d, V) > snr(n, V) + 3


# --------------------------------------------------------------------------- 2. soups and seams


def test_stl_soup_is_denoised_welded_without_cracks(tmp_path):
    V, F, noisy = noisy_sphere()
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "clean.stl")
    trimesh.Trimesh(noisy, F, process=False).export(tmp_path / "noisy.stl")
    out = tmp_path / "den.stl"
    p = run("denoise", tmp_path / "noisy.stl", "-o", out, *FAST)
    assert p.returncode == 0, p.stderr
    c, n, d = (trimesh.load(tmp_path / f, process=False) for f in ("clean.stl", "noisy.stl", "den.stl"))
    assert len(n.vertices) == 3 * len(F)  # written back in the input's own (soup) layout
    np.testing.assert_array_equal(d.faces, n.faces)
    assert_no_cracks(n.vertices, d.vertices)
    assert snr(d.vertices, c.vertices) > snr(n.vertices, c.vertices) + 3


def test_denoise_mesh_welds_what_load_mesh_found(tmp_path):
    V, F, noisy = noisy_sphere(2)
    trimesh.Trimesh(noisy, F, process=False).export(tmp_path / "noisy.stl")
    import warpframe as wf

    m = load_mesh(tmp_path / "noisy.stl")
    out, res = wf.denoise_mesh(m, return_result=True, backend="numpy")
    assert_no_cracks(m.vertices, out.vertices)
    np.testing.assert_array_equal(out.vertices, res.vertices)


def test_noise_on_stl_keeps_the_surface_closed(tmp_path):
    V, F = icosphere(2)
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "clean.stl")
    p = run("noise", tmp_path / "clean.stl", "-o", tmp_path / "noisy.stl", "--seed", 3)
    assert p.returncode == 0, p.stderr
    c, n = (trimesh.load(tmp_path / f, process=False) for f in ("clean.stl", "noisy.stl"))
    assert_no_cracks(c.vertices, n.vertices)


def seam_obj(path, V, F):
    """An OBJ whose faces with x > 0 use their own copy of the texture coordinates: every vertex
    on the border between the two halves is split by trimesh into two vertices (a UV seam)."""
    n = len(V)
    uv = np.column_stack([np.arctan2(V[:, 1], V[:, 0]) / (2 * np.pi) + 0.5, V[:, 2] * 0.5 + 0.5])
    right = V[F].mean(axis=1)[:, 0] > 0
    T = F + np.where(right, n, 0)[:, None]
    lines = ["v %r %r %r" % tuple(v) for v in V.tolist()]
    lines += ["vt %r %r" % tuple(t) for t in np.vstack([uv, uv + [0.0, 0.001]]).tolist()]
    lines += ["f %d/%d %d/%d %d/%d" % (a, d, b, e, c, f) for (a, b, c), (d, e, f) in zip((F + 1).tolist(), (T + 1).tolist())]
    Path(path).write_text("\n".join(lines) + "\n")


def test_obj_uv_seam_is_denoised_welded_without_cracks(tmp_path):
    V, F, noisy = noisy_sphere()
    seam_obj(tmp_path / "clean.obj", V, F)
    seam_obj(tmp_path / "noisy.obj", noisy, F)
    out = tmp_path / "den.obj"
    p = run("denoise", tmp_path / "noisy.obj", "-o", out, *FAST)
    assert p.returncode == 0, p.stderr
    c, n, d = (trimesh.load(tmp_path / f, process=False) for f in ("clean.obj", "noisy.obj", "den.obj"))
    assert len(n.vertices) > len(V)  # trimesh split the seam
    np.testing.assert_array_equal(d.faces, n.faces)
    np.testing.assert_allclose(d.visual.uv, n.visual.uv)
    assert_no_cracks(n.vertices, d.vertices)
    assert snr(d.vertices, c.vertices) > snr(n.vertices, c.vertices) + 3


# --------------------------------------------------------------------------- 16. outputs checked first


@pytest.mark.parametrize("case", ["proc", "extension", "no-extension", "missing-folder", "file-as-folder"])
def test_unusable_output_is_refused_before_any_work(tmp_path, case):
    """The output is checked before the input is even read: the input here is not a mesh, so an
    error about it would mean that work had started."""
    src = tmp_path / "in.ply"
    src.write_bytes(b"this is not a mesh\n" * 20)
    (tmp_path / "afile").write_bytes(b"x")
    out = {"proc": Path("/proc/x.ply"), "extension": tmp_path / "out.xyz", "no-extension": tmp_path / "out",
           "missing-folder": tmp_path / "nope" / "out.ply", "file-as-folder": tmp_path / "afile" / "out.ply"}[case]
    for cmd in ("denoise", "noise"):
        p = run(cmd, src, "-o", out)
        line = assert_one_line_error(p, match=str(out))
        assert "not a readable" not in line and ".tmp" not in line, line
        assert not out.exists()
    assert no_temp_files(tmp_path)


def test_an_empty_file_name_is_named_as_such(tmp_path):
    """Path("") is ".", which read as 'is a directory': the message now says what is wrong."""
    src = tmp_path / "in.ply"
    V, F = icosphere(1)
    trimesh.Trimesh(V, F, process=False).export(src)
    for args, what in ((["", "-o", tmp_path / "o.ply"], "input"), ([src, "-o", ""], "output")):
        p = run("denoise", *args)
        assert p.returncode == 2 and p.stderr.strip() == f"warpframe: error: the {what} file name is empty", p.stderr
    with pytest.raises(MeshFileError, match="the input file name is empty"):
        load_mesh("")


def test_unknown_extension_is_refused_before_the_solve(tmp_path):
    """A mesh whose solve would run for minutes: the refusal comes at once."""
    V, F = icosphere(5)
    src = tmp_path / "big.ply"
    trimesh.Trimesh(V, F, process=False).export(src)
    p = run("denoise", src, "-o", tmp_path / "out.xyz", *FAST, "--tol", "1e-12", "--max-outer", "100000", timeout=60)
    assert_one_line_error(p, match="out.xyz")
    assert "unsupported output format" in p.stderr


def test_atomic_write_errors_name_the_output():
    with pytest.raises(OSError) as info:
        with atomic_write("/proc/warpframe-test.ply") as fh:
            fh.write(b"x")
    assert info.value.filename == "/proc/warpframe-test.ply"


# --------------------------------------------------------------------------- 17. SIGTERM mid-write


def test_sigterm_mid_write_leaves_no_temp_file_and_no_output(tmp_path):
    target = tmp_path / "out.ply"
    code = (
        "import time\n"
        "from warpframe.io import atomic_write\n"
        f"with atomic_write({str(target)!r}) as fh:\n"
        "    for i in range(100000):\n"
        "        fh.write(b'x' * 65536)\n"
        "        if i == 2:\n"
        "            fh.flush(); print('writing', flush=True)\n"
        "        time.sleep(0.01)\n"
    )
    with subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=tmp_path) as proc:
        assert proc.stdout.readline().strip() == "writing"
        assert not no_temp_files(tmp_path)  # the temp file is there, mid-write
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "Traceback" not in err
    assert not target.exists()
    assert no_temp_files(tmp_path)


def test_atomic_write_restores_the_sigterm_handler(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    with atomic_write(tmp_path / "a.bin") as fh:
        fh.write(b"a")
    assert signal.getsignal(signal.SIGTERM) is before
    assert (tmp_path / "a.bin").read_bytes() == b"a"


# --------------------------------------------------------------------------- 19. PLY properties, colours


def ascii_ply_with_extras(path, V, F):
    n, m = len(V), len(F)
    rgb = np.column_stack([np.arange(n) % 256, np.full(n, 7), np.full(n, 200)])
    quality = np.arange(n) * 0.25
    flags = np.arange(m) * 3
    head = ("ply\nformat ascii 1.0\ncomment scanned by hand\ncomment second comment\nobj_info made for a test\n"
            f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float quality\n"
            f"element face {m}\nproperty list uchar int vertex_indices\nproperty int flags\nend_header\n")
    rows = ["%r %r %r %d %d %d %r" % (*v, *c, q) for v, c, q in zip(V.astype(np.float32).tolist(), rgb.tolist(), quality.tolist())]
    rows += ["3 %d %d %d %d" % (*f, g) for f, g in zip(F.tolist(), flags.tolist())]
    Path(path).write_text(head + "\n".join(rows) + "\n")
    return rgb, quality, flags


def test_ply_keeps_extra_properties_comments_and_rgb(tmp_path):
    V, F, noisy = noisy_sphere(2)
    src, out = tmp_path / "in.ply", tmp_path / "out.ply"
    rgb, quality, flags = ascii_ply_with_extras(src, noisy, F)
    p = run("denoise", src, "-o", out, *FAST)
    assert p.returncode == 0, p.stderr
    head = ply_header(out)
    assert "comment scanned by hand" in head and "comment second comment" in head
    assert "obj_info made for a test" in head
    assert "property float quality" in head and "property int flags" in head
    assert "property uchar red" in head and not any("alpha" in h for h in head)
    raw = trimesh.load(out, process=False).metadata["_ply_raw"]
    vd, fd = raw["vertex"]["data"], raw["face"]["data"]
    np.testing.assert_array_equal(vd["quality"].reshape(-1), quality.astype(np.float32))
    np.testing.assert_array_equal(np.column_stack([vd[c].reshape(-1) for c in ("red", "green", "blue")]), rgb)
    np.testing.assert_array_equal(fd["flags"].reshape(-1), flags)
    back = load_mesh(out)
    np.testing.assert_array_equal(back.faces, F)
    assert snr(back.vertices, V) > snr(noisy, V)


@pytest.mark.parametrize("ext", ["stl", "off"])
@pytest.mark.parametrize("cmd", ["denoise", "noise"])
def test_colours_dropped_by_the_format_get_a_notice(tmp_path, ext, cmd):
    V, F, noisy = noisy_sphere(2)
    src = tmp_path / "in.ply"
    colours = np.tile(np.array([[10, 20, 30, 255]], dtype=np.uint8), (len(V), 1))
    trimesh.Trimesh(noisy, F, vertex_colors=colours, process=False).export(src)
    p = run(cmd, src, "-o", tmp_path / f"out.{ext}", *(FAST if cmd == "denoise" else []))
    assert p.returncode == 0, p.stderr
    notes = [ln for ln in p.stderr.splitlines() if ln.startswith("warpframe: note:") and "float32" not in ln]
    assert len(notes) == 1 and "colours" in notes[0] and f"out.{ext}" in notes[0], p.stderr
    # a format that holds them: no notice, and the colours are there
    p = run(cmd, src, "-o", tmp_path / "out.ply", *(FAST if cmd == "denoise" else []))
    assert p.returncode == 0 and "note:" not in p.stderr, p.stderr
    np.testing.assert_array_equal(trimesh.load(tmp_path / "out.ply", process=False).visual.vertex_colors, colours)


def test_coff_colours_that_are_not_read_get_a_notice(tmp_path):
    body = "4 2 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n1 1 0 9 9 9 255\n3 0 1 2\n3 1 3 2\n"
    (tmp_path / "c.off").write_text("COFF\n" + body)
    notices = []
    m = load_mesh(tmp_path / "c.off", notices=notices)
    assert len(m.vertices) == 4 and notices == [f"{tmp_path / 'c.off'}: the per-vertex colours of a COFF file are "
                                                "not read; they are not in the output"]
    plain = "".join(line.rsplit(" ", 4)[0] + "\n" if i < 4 else line + "\n"
                    for i, line in enumerate(body.splitlines()[1:]))
    (tmp_path / "p.off").write_text("OFF\n4 2 0\n" + plain)
    notices = []
    assert len(load_mesh(tmp_path / "p.off", notices=notices).vertices) == 4 and notices == []


def test_a_glb_of_several_meshes_is_merged_with_a_notice(tmp_path):
    V, F = icosphere(1)
    trimesh.Scene([trimesh.Trimesh(V, F, process=False), trimesh.Trimesh(V + 3.0, F, process=False)]).export(
        tmp_path / "two.glb")
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "one.glb")
    notices = []
    assert len(load_mesh(tmp_path / "two.glb", notices=notices).vertices) == 2 * len(V)
    assert notices == [f"{tmp_path / 'two.glb'}: its 2 meshes (scene nodes) are merged into one; the output holds "
                       "them as one mesh"]
    notices = []
    assert len(load_mesh(tmp_path / "one.glb", notices=notices).vertices) == len(V) and notices == []


def test_formats_that_lose_precision_or_alpha_say_so(tmp_path):
    """A double PLY written as STL or GLB is rounded to float32, and RGBA colours written as OBJ
    lose their alpha: each with a notice that names the output (a float32 input, or a PLY
    output, gets none)."""
    from warpframe.io import META, dropped_on_save

    V, F, noisy = noisy_sphere(1)
    src = tmp_path / "in.ply"
    rgba = np.tile(np.array([[10, 20, 30, 128]], dtype=np.uint8), (len(V), 1))
    save_mesh(trimesh.Trimesh(noisy, F, vertex_colors=rgba, process=False), src)  # double coordinates
    m = load_mesh(src)
    assert m.metadata[META]["dtype"] == "float64"
    for ext in ("stl", "glb"):
        notes = [n for n in dropped_on_save(m, tmp_path / f"o.{ext}") if "float32" in n]
        assert len(notes) == 1 and f"o.{ext}" in notes[0]
    assert any("colour alpha" in n for n in dropped_on_save(m, tmp_path / "o.obj"))
    assert dropped_on_save(m, tmp_path / "o.ply") == []
    m.metadata[META]["dtype"] = "float32"  # as a float32 file records it
    assert not any("float32" in n for n in dropped_on_save(m, tmp_path / "o.stl"))
    p = run("noise", src, "-o", tmp_path / "out.stl")
    assert p.returncode == 0 and "hold float32 coordinates only" in p.stderr, p.stderr


# --------------------------------------------------------------------------- 20a. OBJ relative indices


def test_obj_negative_indices(tmp_path):
    V, F = icosphere(2)
    vt = np.column_stack([V[:, 0] * 0.5 + 0.5, V[:, 1] * 0.5 + 0.5])
    # absolute and relative versions of the same file: each face right after its last vertex
    absolute, relative = ["# absolute"], ["# relative"]
    done = 0
    order = np.argsort(F.max(axis=1), kind="stable")
    for fi in order.tolist():
        need = int(F[fi].max()) + 1
        for i in range(done, need):
            for out in (absolute, relative):
                out.append("v %r %r %r" % tuple(V[i].tolist()))
                out.append("vt %r %r" % tuple(vt[i].tolist()))
                out.append("vn %r %r %r" % tuple(V[i].tolist()))
        done = max(done, need)
        a = (F[fi] + 1).tolist()
        r = (F[fi] - done).tolist()  # -1 is the last vertex so far
        absolute.append("f " + " ".join(f"{i}/{i}/{i}" for i in a))
        relative.append("f " + " ".join(f"{i}/{i}/{i}" for i in r))
        relative.append("# a comment -1 -2")
    (tmp_path / "abs.obj").write_text("\n".join(absolute) + "\n")
    (tmp_path / "rel.obj").write_text("\n".join(relative) + "\n")
    a, r = load_mesh(tmp_path / "abs.obj"), load_mesh(tmp_path / "rel.obj")
    np.testing.assert_array_equal(r.vertices, a.vertices)
    np.testing.assert_array_equal(r.faces, a.faces)
    np.testing.assert_array_equal(r.visual.uv, a.visual.uv)
    # plain v-only relative faces, and through the CLI
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0.2\nf -3 -1 -2\n")
    t = load_mesh(tmp_path / "tri.obj")
    np.testing.assert_array_equal(t.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]])
    np.testing.assert_array_equal(t.faces, [[0, 1, 2], [1, 3, 2]])
    p = run("denoise", tmp_path / "rel.obj", "-o", tmp_path / "out.ply", *FAST)
    assert p.returncode == 0, p.stderr


def test_obj_relative_indices_rewrite_only_face_references():
    from warpframe.io import _obj_absolute_indices

    src = b"v 0 0 -1\nv 1 0 0\nvt 0 0\nv 0 1 0\nf -3/-1 -2/-1 -1/-1 # -1\n  f\t-1 -2 -3\n"
    assert _obj_absolute_indices(src, "x") == b"v 0 0 -1\nv 1 0 0\nvt 0 0\nv 0 1 0\nf 1/1 2/1 3/1 # -1\n  f\t3 2 1\n"


def test_obj_vertices_in_no_face_are_kept_in_file_order(tmp_path):
    """Without texture coordinates every v line is a vertex, as in PLY and OFF: the ones no face
    references stay where they are and the numbering is the file's (before, the first of them
    went missing and every later vertex moved up one). Face normals do not change that. With
    texture coordinates (trimesh splits v/vt pairs) a notice says how many are not kept."""
    V, F = icosphere(2)
    V = np.vstack([[[9.0, 9.0, 9.0]], V, [[5.0, 5.0, 5.0]]])  # vertex 1 and the last one: in no face
    F = F + 1
    v_lines = "".join("v %r %r %r\n" % tuple(x) for x in V.tolist())
    plain = v_lines + "".join("f %d %d %d\n" % tuple(f) for f in (F + 1).tolist())
    normals = v_lines + "vn 0 0 1\n" + "".join("f %d//1 %d//1 %d//1\n" % tuple(f) for f in (F + 1).tolist())
    for name, text in (("plain.obj", plain), ("normals.obj", normals)):
        (tmp_path / name).write_text(text)
        m = load_mesh(tmp_path / name)
        np.testing.assert_array_equal(m.vertices, V)
        np.testing.assert_array_equal(m.faces, F)
    p = run("denoise", tmp_path / "plain.obj", "-o", tmp_path / "out.obj", *FAST)
    assert p.returncode == 0, p.stderr
    out = load_mesh(tmp_path / "out.obj")
    np.testing.assert_array_equal(out.vertices[[0, -1]], V[[0, -1]])  # isolated: exactly where they were
    assert snr(out.vertices[1:-1], V[1:-1]) > 30  # the sphere itself in the same order
    textured = v_lines + "vt 0 0\n" + "".join("f %d/1 %d/1 %d/1\n" % tuple(f) for f in (F + 1).tolist())
    (tmp_path / "uv.obj").write_text(textured)
    notices = []
    assert len(load_mesh(tmp_path / "uv.obj", notices=notices).vertices) == len(V) - 2
    assert notices == [f"{tmp_path / 'uv.obj'}: 2 of its {len(V)} vertices are in no face; with texture coordinates "
                       "they are not kept (the output numbers the rest from 1)"]


def test_obj_groups_and_continued_lines_keep_one_vertex_per_v_line(tmp_path):
    """Material and object groups split trimesh's mesh, and in file order each part took a copy
    of every vertex (a 162-vertex sphere in two usemtl groups loaded as 324 vertices); a face
    line continued with a backslash lost its face where the reference was cut with it."""
    V, F = icosphere(2)
    half = len(F) // 2
    text = "".join("v %r %r %r\n" % tuple(x) for x in V.tolist()) + "vn 0 0 1\nusemtl a\no part\n"
    text += "".join("f %d//1 %d//1 %d//1\n" % tuple(f) for f in (F[:half] + 1).tolist()) + "usemtl b\ng other\n"
    a, b, c = (F[half] + 1).tolist()
    text += f"f {a}//1 {b}//1\\\r\n  {c}//1\r\n"  # a continued line, CRLF
    text += "".join("f %d %d %d\n" % tuple(f) for f in (F[half + 1:] + 1).tolist())
    (tmp_path / "groups.obj").write_text(text)
    m = load_mesh(tmp_path / "groups.obj")
    np.testing.assert_array_equal(m.vertices, V)
    np.testing.assert_array_equal(m.faces, F)
    (tmp_path / "rel.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 \\\n -1\nv 5 5 5\n")
    np.testing.assert_array_equal(load_mesh(tmp_path / "rel.obj").faces, [[0, 1, 2]])  # relative, continued


def test_obj_with_a_byte_order_mark_reads_as_without(tmp_path):
    """A UTF-8 BOM before the first line hid its v keyword: every face then pointed one vertex off."""
    V, F = icosphere(1)
    text = "".join("v %r %r %r\n" % tuple(x) for x in V.tolist()) + "".join("f %d %d %d\n" % tuple(f) for f in (F + 1).tolist())
    (tmp_path / "plain.obj").write_text(text)
    (tmp_path / "bom.obj").write_bytes(b"\xef\xbb\xbf" + text.encode())
    a, b = load_mesh(tmp_path / "plain.obj"), load_mesh(tmp_path / "bom.obj")
    np.testing.assert_array_equal(b.vertices, V)
    np.testing.assert_array_equal(b.faces, a.faces)


def test_obj_relative_index_before_the_first_vertex_is_an_error(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 -2 -1\n")
    with pytest.raises(MeshFileError, match="bad.obj"):
        load_mesh(tmp_path / "bad.obj")


# --------------------------------------------------------------------------- 20b. -o a directory


def test_output_that_is_a_directory_says_so(tmp_path):
    V, F = icosphere(1)
    src = tmp_path / "in.ply"
    trimesh.Trimesh(V, F, process=False).export(src)
    (tmp_path / "somedir").mkdir()
    for cmd in ("denoise", "noise"):
        for extra in ([], ["--force"]):
            p = run(cmd, src, "-o", tmp_path / "somedir", *extra)
            line = assert_one_line_error(p, match="is a directory")
            assert "--force" not in line, line
    assert os.listdir(tmp_path / "somedir") == []


def test_truncated_or_faceless_ascii_ply_is_named(tmp_path):
    """PLY files are parsed without trimesh's scene round trip; a cut-off ASCII file, whose parse
    holds no faces, is still reported as unreadable, and a point cloud as having no faces."""
    head = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    whole = tmp_path / "whole.ply"
    whole.write_text(head + "3 0 1 2\n")
    m = load_mesh(whole)
    assert m.faces.tolist() == [[0, 1, 2]] and np.asarray(m.vertices).shape == (3, 3)
    cut = tmp_path / "cut.ply"
    cut.write_text(head)
    with pytest.raises(MeshFileError, match=r"cut.ply: not a readable PLY mesh \(the header declares 1 face, none"):
        load_mesh(cut)
    cloud = tmp_path / "cloud.ply"
    cloud.write_text(head.replace("element face 1\nproperty list uchar int vertex_indices\n", ""))
    with pytest.raises(MeshFileError, match="cloud.ply: the mesh has no faces"):
        load_mesh(cloud)
