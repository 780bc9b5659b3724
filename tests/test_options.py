"""One place for defaults and choices (warpframe.options), the reusable Denoiser, and the small
public helpers that the other suites only use indirectly."""

import dataclasses

import numpy as np
import pytest
import trimesh

import warpframe as wf
from warpframe import cli
from warpframe.io import MeshFileError, load_mesh
from warpframe.meshes import cad_part, icosphere
from warpframe.model import field_normalization
from warpframe.options import PAPER, SURFACE, Options

from backends import fast_backends


@pytest.fixture(scope="module")
def noisy_part():
    V, F = cad_part()
    return V, F, wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=2)[0]


# ------------------------------------------------------------------ Options


def test_resolve_fills_the_measured_defaults():
    s = Options().resolve("surface")
    assert (s.lam, s.nu, s.odd_weight, s.polish, s.sharpness, s.displacement) == (
        SURFACE.lam, SURFACE.nu["l1+l2"], SURFACE.odd_weight, SURFACE.polish, SURFACE.sharpness, SURFACE.displacement)
    f = Options().resolve("field")
    assert (f.lam, f.nu, f.odd_weight, f.polish) == (PAPER.lam, PAPER.nu["l1+l2"], PAPER.odd_weight, 0)
    # the surface λ and ν were measured for "l1+l2" only
    l2 = Options(fidelity="l2").resolve("surface")
    assert (l2.nu, l2.odd_weight) == (PAPER.nu["l2"], SURFACE.odd_weight)
    assert Options(lam=3.0, nu=1.5).resolve("surface").model() == {
        "lam": 3.0, "nu": 1.5, "fidelity": "l1+l2", "group": "coordinate", "odd_weight": 0.0}


def test_options_are_frozen_and_checked():
    o = Options()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.lam = 2.0
    with pytest.raises(TypeError, match="'lamda'"):
        o.replace(lamda=2.0)
    with pytest.raises(ValueError, match="lam"):
        Options(lam=-1.0).resolve()
    with pytest.raises(ValueError, match="polish"):
        Options(polish=-1).resolve()
    with pytest.raises(TypeError, match="'unfold'"):
        Options(unfold="yes").resolve()
    assert Options().resolve().unfold is False and Options(unfold=True).resolve().unfold is True
    with pytest.raises(ValueError, match="Unknown kind"):
        o.resolve("volume")
    with pytest.raises(TypeError, match="warpframe.Options"):
        wf.denoise(*icosphere(1), {"lam": 2.0})


def test_cli_reads_the_same_defaults():
    args = cli.build_parser().parse_args(["denoise", "in.ply", "-o", "out.ply"])
    o = Options().replace(**cli._solver_kwargs(args))
    assert o == Options()  # the command line's defaults are the library's
    args = cli.build_parser().parse_args(["denoise", "in.ply", "-o", "out.ply", "--lam", "5", "--schedule", "paper"])
    assert Options().replace(**cli._solver_kwargs(args)).resolve().model()["lam"] == 5.0


def test_explicit_cpu_device_selects_warp(noisy_part):
    V, F, noisy = noisy_part
    assert wf.denoise(noisy, F, device="cpu", max_outer=2).backend == "warp"


# ------------------------------------------------------------------ Denoiser


@pytest.mark.parametrize("backend, device", [("numpy", None)] + fast_backends())
def test_denoiser_reuses_its_tables_and_matches_one_shot_calls(noisy_part, backend, device):
    V, F, noisy = noisy_part
    dn = wf.Denoiser(F, len(V), backend=backend, device=device, max_outer=30)
    other = noisy + 0.01 * np.random.default_rng(7).standard_normal(noisy.shape) * np.ptp(noisy)
    a, b = dn.denoise(noisy), dn.denoise(other, lam=50.0)
    assert len(dn.built_for) == 1  # one set of device tables served both inputs
    ra = wf.denoise(noisy, F, backend=backend, device=device, max_outer=30)
    rb = wf.denoise(other, F, backend=backend, device=device, max_outer=30, lam=50.0)
    assert np.array_equal(a.vertices, ra.vertices) and a.energy == ra.energy
    assert np.array_equal(b.vertices, rb.vertices) and b.params["lam"] == 50.0
    field = noisy[:, 2]
    assert np.array_equal(dn.denoise_field(field).vertices,
                          wf.denoise_field(field, F, backend=backend, device=device, max_outer=30).vertices)


def test_denoiser_checks_the_row_count(noisy_part):
    V, F, noisy = noisy_part
    dn = wf.Denoiser(wf.build_topology(F, len(V)))
    with pytest.raises(ValueError, match="rows, but the mesh has"):
        dn.denoise(noisy[:-1])
    with pytest.raises(ValueError, match="rows, but the mesh has"):
        dn.denoise_field(noisy[:-1, 0])
    with pytest.raises(TypeError, match="n_vertices"):
        wf.Denoiser(F, Options())  # options are a keyword, never the vertex count
    for make in (wf.Denoiser, wf.Frame):  # one check for both: a count below 1 is named as such
        with pytest.raises(ValueError, match="'n_vertices' must be at least 1, but got -1"):
            make(F, -1)
        with pytest.raises(TypeError, match="integer for 'n_vertices', but got float 2.5"):
            make(F, 2.5)
    with pytest.raises(ValueError, match="topology has"):
        wf.Denoiser(dn.topology, len(V) + 1)


# ------------------------------------------------------------------ small public helpers


def test_field_normalization():
    F = np.array([[0.0, 10.0], [4.0, 10.0], [2.0, 14.0]])
    centre, scale = field_normalization(F)
    np.testing.assert_array_equal(centre, [2.0, 12.0])
    assert scale == 4.0  # the largest column range
    assert field_normalization(np.full(5, 3.0)) == (pytest.approx([3.0]), 1.0)  # constant: unit scale


def test_load_mesh_reads_what_was_written_and_names_bad_files(tmp_path):
    V, F = icosphere(1)
    p = tmp_path / "s.ply"
    trimesh.Trimesh(V, F, process=False).export(p)
    m = load_mesh(p)
    np.testing.assert_allclose(m.vertices, V, rtol=1e-6)
    np.testing.assert_array_equal(m.faces, F)
    with pytest.raises(MeshFileError, match="no such file"):
        load_mesh(tmp_path / "missing.ply")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat garbage\n")
    with pytest.raises(MeshFileError, match="bad.ply"):
        load_mesh(tmp_path / "bad.ply")


def test_denoise_mesh_keeps_everything_but_the_positions(noisy_part):
    V, F, noisy = noisy_part
    colours = np.tile(np.array([[10, 20, 30, 255]], dtype=np.uint8), (len(V), 1))
    mesh = trimesh.Trimesh(noisy, F, vertex_colors=colours, process=False)
    before = mesh.vertices.copy()
    out, res = wf.denoise_mesh(mesh, return_result=True, max_outer=20)
    np.testing.assert_array_equal(mesh.vertices, before)  # the input is not modified
    np.testing.assert_array_equal(out.faces, F)
    np.testing.assert_array_equal(out.visual.vertex_colors, colours)
    np.testing.assert_array_equal(out.vertices, res.vertices)
    assert wf.snr(out.vertices, V) > wf.snr(noisy, V)
    with pytest.raises(TypeError, match="trimesh.Trimesh"):
        wf.denoise_mesh((noisy, F))
