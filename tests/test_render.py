"""Headless renders: a view that faces the surface, panels that line up, and extreme scales."""

import numpy as np

from warpframe import render
from warpframe.meshes import cad_part, tri_grid


def _tilted_patch():
    """A nearly flat patch (a height field, like a scan) in a tilted plane that contains the
    old fixed view's viewing direction, so that view sees it edge-on."""
    V, F = tri_grid(12, 9)
    V = V.astype(float).copy()
    V[:, 2] = 0.01 * np.sin(V[:, 0])
    d = render._view_matrix(20.0, -60.0)[1]  # the old default's viewing direction
    u = np.cross(d, [0.3, 0.4, 0.87])
    u /= np.linalg.norm(u)
    n = np.cross(d, u)
    return V @ np.stack([d, u, n]), F, n


def test_the_default_view_faces_a_scan():
    V, F, normal = _tilted_patch()
    R = render.facing_view(V, F)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    depth = R[1]
    assert abs(depth @ normal) > 0.999  # looking straight at the patch, not edge-on
    area = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]).sum(axis=0)
    assert area @ depth < 0  # from the side its faces point to
    # the old fixed view saw this patch edge-on
    assert abs(render._view_matrix(20.0, -60.0)[1] @ normal) < 1e-9


def test_panels_of_a_row_share_one_frame(monkeypatch, tmp_path):
    V, F = cad_part(8)
    calls = []
    real = render.draw_mesh
    monkeypatch.setattr(render, "draw_mesh", lambda ax, V, F, **kw: calls.append(kw) or real(ax, V, F, **kw))
    render.render_grid([[(V, F), (0.5 * V + 0.2, F)], [(V, F)]], tmp_path / "g.png", titles=[["a", "b"], ["c"]])
    assert len(calls) == 3
    first, second = calls[0], calls[1]
    assert first["frame"] is second["frame"] and first["zoom"] == second["zoom"]  # the row lines up
    assert calls[2]["frame"] is not first["frame"]  # each row its own


def test_extreme_coordinates_render_visibly(tmp_path):
    import matplotlib.image as mpimg

    V, F = cad_part(8)
    for scale in (1e300, 1e-300):
        path = render.render_meshes([(V * scale, F)], tmp_path / f"m{scale:g}.png")
        img = mpimg.imread(path)[..., :3]
        assert img.std() > 0.05, f"blank render at scale {scale:g}"


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "warpframe.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_cli_render_options(tmp_path):
    import matplotlib.image as mpimg
    import trimesh

    V, F = cad_part(8)
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    trimesh.Trimesh(V, F, process=False).export(a)
    trimesh.Trimesh(V + 0.01, F, process=False).export(b)
    out = tmp_path / "r.png"
    p = _cli("render", a, b, "-o", out, "--title", "clean, as built", "--title", "shifted, by 0.01",
             "--size", 2, "--dpi", 50, "--zoom", -0.2, 0.2, -0.2, 0.2)
    assert p.returncode == 0, p.stderr
    img = mpimg.imread(out)
    assert img.shape[:2] == (100, 200)  # two 2-inch panels at 50 dpi
    assert img[..., :3].std() > 0.05
    for args, msg in [(["--elev", 10], "--elev and --azim"), (["--title", "x"], "1 title(s) for 2 mesh(es)"),
                      (["--title", "x", "--title", "y", "--titles", "x,y"], "not both"), (["--dpi", 0], "--dpi"),
                      (["--zoom", "nan", 0, 0, 1], "zoom limits must be finite"),
                      (["--zoom", 1, 1, 0, 0], "X0 < X1 and Y0 < Y1")]:
        p = _cli("render", a, b, "-o", tmp_path / "bad.png", *args)
        assert p.returncode == 2 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, (args, p.stderr)
