"""The ``warpframe`` command line.

Every bad input is one line on stderr and exit status 2; an interrupt exits 130 and leaves no
partial output; status 1 is kept for internal errors. Outputs are written atomically and never
over an input, nor over an existing file without ``--force``.
"""

from __future__ import annotations

import argparse
import builtins
import contextlib
import logging
import os
import signal
import sys
import tempfile
import threading
import warnings

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_SOME_FAILED, EXIT_INTERRUPT = 0, 1, 2, 3, 130


class UsageError(Exception):
    """A problem with the command line or its inputs (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump; main() adds the "warpframe: error:" prefix
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _number(s: str) -> float:
    """A float from the command line; its range is checked by the API, which names the parameter."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {s!r}") from None
    return v


def _seed(s: str) -> int:
    """A random seed: a non-negative integer."""
    try:
        v = int(s)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {s!r}")
    return v


def _device(s: str):
    return int(s) if s.isdigit() else s


def _add_solver_options(p):
    from .options import (BACKEND_CHOICES, DISPLACEMENTS, DTYPE_CHOICES, FIDELITIES, GROUPS, PAPER, SCHEDULES,
                          SURFACE, Options)

    o = Options()
    g = p.add_argument_group("model and solver")
    g.add_argument("--lam", type=_number, default=None,
                   help=f"quadratic fidelity weight λ (default: from the noise estimate for l1+l2; with --no-auto "
                        f"{SURFACE.lam:g}; {PAPER.lam:g} for the other fidelities)")
    g.add_argument("--nu", type=_number, default=None,
                   help="regulariser weight ν (default: from the noise estimate for l1+l2; with --no-auto "
                        + ", ".join(f"{v:g} for {k}" for k, v in SURFACE.nu.items()) + ")")
    g.add_argument("--fidelity", default=o.fidelity, choices=FIDELITIES,
                   help=f"data term: ℓ1 + λ/2·ℓ2² (the paper), ℓ1 only, or ½ℓ2² only (default {o.fidelity})")
    g.add_argument("--group", default=o.group, choices=GROUPS,
                   help="one group of the ν term: a vertex's 6 high-pass coefficients of one coordinate (the "
                        "paper's eq. 6), all of a vertex's coefficients (rotation invariant), or single coefficients "
                        f"(default {o.group})")
    g.add_argument("--odd-weight", type=_number, default=None,
                   help=f"weight in [0, 1] of the first-difference (odd) high-pass rows; 1 is the paper's model "
                        f"(default {SURFACE.odd_weight:g})")
    g.add_argument("--polish", type=int, default=None,
                   help=f"Taubin iterations after the solve (default: from the noise estimate; with --no-auto "
                        f"{SURFACE.polish})")
    g.add_argument("--sharpness", type=_number, default=None,
                   help="exponent p of the polish's neighbour weights max(n_i.n_j, 0)^p; 0 is uniform "
                        f"(default {SURFACE.sharpness:g})")
    g.add_argument("--displacement", default=None, choices=DISPLACEMENTS,
                   help="'normal': vertices move only along the denoised normals, keeping the input's sampling "
                        f"(default: from the noise estimate; with --no-auto {SURFACE.displacement})")
    g.add_argument("--normal-filter", type=int, default=None,
                   help="iterations of bilateral normal filtering after the other stages, the boundary held "
                        "(default: from the noise estimate; with --no-auto 0)")
    g.add_argument("--unfold", default=None, action=argparse.BooleanOptionalAction,
                   help="the fold guard: no folded face that the input does not have (default off: it costs "
                        "sharp parts accuracy)")
    g.add_argument("--pin-boundary", default=None, action=argparse.BooleanOptionalAction,
                   help="vertices on open boundaries (rims of holes and of open scans) keep their input positions "
                        "(default off)")
    g.add_argument("--backend", default=o.backend, choices=BACKEND_CHOICES,
                   help="solver backend; 'auto' picks Warp on CUDA when present, else OpenCL when a platform is "
                        "found, else Warp on the CPU (default auto)")
    g.add_argument("--device", type=_device, default=None, help="'cpu', 'cuda:0', or an OpenCL device index/name")
    g.add_argument("--dtype", default=None, choices=DTYPE_CHOICES,
                   help="working precision of the fast backends (default float32)")
    g.add_argument("--tol", type=_number, default=o.tol,
                   help="stop when the duality gap certifies this relative distance to the minimum energy, "
                        f"(E - E*)/E* (default {o.tol:g})")
    g.add_argument("--max-outer", type=int, default=o.max_outer,
                   help=f"maximum outer iterations, i.e. convergence checks (default {o.max_outer})")
    g.add_argument("--inner-iters", type=int, default=None,
                   help="iterations per outer iteration (default: 10 primal-dual, 5 'fast', 25 'paper')")
    g.add_argument("--auto", default=None, action=argparse.BooleanOptionalAction,
                   help="choose --lam, --nu, --polish, --displacement and --normal-filter (those not given) from the "
                        "input's noise estimate ('warpframe estimate'); a component too small to read (fewer than "
                        "40 vertices off its open boundaries and 100 in all) then keeps its positions unless --lam "
                        "and --nu are both given; --no-auto takes the fixed defaults (default on)")
    g.add_argument("--strength", type=_number, default=None,
                   help="with --auto: treat the noise as this many times its estimate; above 1 smooths more "
                        "(until λ reaches its floor of 10, with outliers from about 3 on), below 1 keeps more detail "
                        "(default: 1, and when what it removes is structure rather than white noise, halved until "
                        "what is removed is mostly rough; a given value is used as it is)")
    g.add_argument("--schedule", default=None, choices=tuple(SCHEDULES),
                   help="solver: 'primal-dual' (default; 'fast' for --fidelity l1), or ALM-APG with the "
                        "'fast' or the paper's penalty schedule")


#: The command-line options that are fields of warpframe.Options.
_OPTION_ARGS = ("lam", "nu", "fidelity", "group", "odd_weight", "polish", "sharpness", "displacement", "unfold",
                "backend", "device", "dtype", "tol", "max_outer", "inner_iters", "schedule", "auto", "strength",
                "pin_boundary", "normal_filter")


def _solver_kwargs(args) -> dict:
    """The Options overrides the command line gives (None: the measured default)."""
    return {name: getattr(args, name) for name in _OPTION_ARGS if getattr(args, name) is not None}


@contextlib.contextmanager
def _naming(path):
    """A mesh that welding leaves empty is a bad input: its error names the file, as the others do."""
    from .io import WeldError

    try:
        yield
    except WeldError as exc:
        raise UsageError(f"{path}: {exc}") from None


def _notice(msg: str, args) -> None:
    if not getattr(args, "quiet", False):
        print(f"warpframe: note: {msg}", file=sys.stderr)


# --------------------------------------------------------------------------- subcommands


def _load_for_output(args):
    """Check ``args.output`` before any work, load ``args.input``, and print the notices of both
    (polygons triangulated, attributes the output format drops)."""
    from .io import FORMATS, check_output, dropped_on_save, load_mesh

    check_output(args.output, inputs=[args.input], force=args.force, formats=FORMATS)
    notices: list[str] = []
    mesh = load_mesh(args.input, notices=notices)
    notices += dropped_on_save(mesh, args.output)
    for n in notices:
        _notice(n, args)
    return mesh


def cmd_denoise(args) -> int:
    from .api import denoise_mesh
    from .io import json_text, save_mesh

    mesh = _load_for_output(args)
    progress = (not args.quiet) and _stderr_is_terminal()
    with _naming(args.input):
        out, res = denoise_mesh(mesh, progress=progress, return_result=True, **_solver_kwargs(args))
    save_mesh(out, args.output, inputs=[args.input], force=args.force)
    stats = {"input": str(args.input), "output": str(args.output), "vertices": len(mesh.vertices),
             "faces": len(mesh.faces), **res.stats()}
    if args.json:
        print(json_text(stats))
    elif not args.quiet and not res.solves:
        print(f"{args.output}: {stats['vertices']} vertices, as they were (no component large enough to read), "
              f"{res.seconds:.2f} s")
    elif not args.quiet:
        print(f"{args.output}: {stats['vertices']} vertices, {res.operator_applications} operator applications, "
              f"{'converged' if res.converged else 'not converged'}, {res.seconds:.2f} s ({res.backend} on {res.device})")
    if args.strength is not None and not res.params["auto"]:
        _notice("--strength has no effect: the parameters it scales were given, --no-auto was set, the fidelity "
                "is not l1+l2, or the mesh is too small to estimate its noise", args)
    elif args.strength is not None and "lam" in res.params["auto"] and res.params["lam"] <= _lam_floor():
        _notice(f"λ is at its floor ({_lam_floor():g}): a larger --strength smooths no more; --lam below "
                "it, or --nu above the chosen one, smooths more", args)
    if res.params.get("kept_vertices"):
        from .estimate import AUTO_MIN_INTERIOR, SMALL_COMPONENT

        k = res.params["kept_vertices"]
        _notice(f"kept {k} vert{'ices' if k != 1 else 'ex'} as they were: components too small to read (fewer than "
                f"{AUTO_MIN_INTERIOR} vertices off their open boundaries and {SMALL_COMPONENT} in all); --lam with "
                "--nu, or --no-auto, solves every component", args)
    if res.solves > 1:
        _notice(f"what strength 1 removed was not white noise but structure: denoised again at strength "
                f"{res.params['strength']:g} to keep it ({res.solves} solves); --strength sets it", args)
    if not res.converged and not args.quiet:
        print(_unconverged_line(res), file=sys.stderr)
    if stats.get("new_folds") and not args.quiet:
        k = stats["new_folds"]
        print(f"warpframe: {k} face{'s' if k != 1 else ''} of the output fold{'' if k != 1 else 's'} where the "
              "input's did not; --unfold removes them", file=sys.stderr)
    return EXIT_OK


def _unconverged_line(res) -> str:
    """One line for a run that stopped at --max-outer: where it stands, and what to do."""
    from .options import RESIDUAL_TOL

    head = f"warpframe: not converged after {res.outer_iterations} outer iterations"
    if res.gap:
        return (f"{head} (relative gap {res.gap[-1]:.1e} > --tol {res.params['tol']:g}); the mesh was written as "
                "it stands: raise --max-outer, or loosen --tol.")
    # "l1" has no gap certificate and stops on ALM's residual, which --tol does not set
    return (f"{head} (residual {res.residual[-1]:.1e} > {RESIDUAL_TOL:g}, the rule of --fidelity l1); the mesh "
            "was written as it stands: raise --max-outer.")


def cmd_noise(args) -> int:
    from .io import save_mesh, welded
    from .noise import add_mixed_noise

    mesh = _load_for_output(args)
    with _naming(args.input):
        V, F, inverse = welded(mesh)  # copies of a vertex (STL soups, UV seams) get the same noise: no cracks
    noisy, mask = add_mixed_noise(V, F, impulse_ratio=args.impulse_ratio, sigma=args.sigma,
                                  mu=args.mu, amplitude=args.amplitude, scale=args.scale, direction=args.direction,
                                  seed=args.seed)
    if inverse is not None:
        noisy, mask = noisy[inverse], mask[inverse]
    out = mesh.copy()
    out.vertices = noisy
    save_mesh(out, args.output, inputs=[args.input], force=args.force)
    if not args.quiet:
        print(f"{args.output}: {len(noisy)} vertices, {int(mask.sum())} impulses")
    return EXIT_OK


def cmd_estimate(args) -> int:
    from .estimate import AUTO_MIN_INTERIOR, SMALL_COMPONENT, estimable, estimate_noise, readable_part
    from .io import json_text, load_mesh, welded
    from .topology import build_topology

    mesh = load_mesh(args.input)
    with _naming(args.input):
        V, F, _ = welded(mesh)
    n_welded = len(V)
    topo = build_topology(F, len(V))
    part = readable_part(topo)  # what 'denoise' reads
    if part.kept and not len(part.faces):
        raise UsageError(f"{args.input}: every component is too small to read (fewer than {AUTO_MIN_INTERIOR} "
                         f"vertices off its open boundaries and {SMALL_COMPONENT} in all): no estimate")
    if part.kept:
        _notice(f"the estimate reads the components large enough, as 'denoise' does: {part.kept} "
                f"vert{'ices' if part.kept != 1 else 'ex'} of smaller ones left out", args)
        V = V[part.vertices]
        topo = build_topology(part.faces, len(V))
    if not estimable(topo):
        _notice(f"fewer than {AUTO_MIN_INTERIOR} vertices off the open boundaries: 'denoise' takes the fixed "
                "defaults, not this estimate", args)
    est = estimate_noise(V, topology=topo).as_dict()
    if args.json:
        print(json_text({"input": str(args.input), "vertices": len(mesh.vertices), "welded_vertices": n_welded,
                         "left_out_vertices": part.kept, **est}))
    else:
        print(f"{args.input}: Gaussian σ {est['sigma']:.3f} along the normals, {est['tangential']:.3f} per tangent "
              f"direction (tangential share {est['tangential_share']:.2f}); outliers "
              f"{100 * est['outlier_ratio']:.1f} % of ±{est['outlier_amplitude']:.2f} "
              f"({100 * est['isolated_outliers']:.1f} % isolated, offset across/along the normal "
              f"{est['outlier_tangent']:.2f}); in mean edge lengths "
              f"({est['edge_length']:.4g})")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from .io import json_text

    import numpy as np

    from .io import load_mesh
    from .metrics import normal_error, snr, vertex_error

    a = load_mesh(args.input)
    t = load_mesh(args.truth)
    if len(a.vertices) != len(t.vertices):
        raise UsageError(f"{args.input} has {len(a.vertices)} vertices but {args.truth} has {len(t.vertices)}")
    if a.faces.shape != t.faces.shape or not np.array_equal(a.faces, t.faces):
        raise UsageError(f"{args.input} and {args.truth} do not have the same faces")
    stats = {"snr_db": snr(a.vertices, t.vertices), "theta_deg": normal_error(a.vertices, a.faces, t.vertices),
             "vertex_rms": vertex_error(a.vertices, t.vertices)}
    if args.json:  # strict JSON: the SNR of identical meshes (infinite) is null
        print(json_text(stats))
    else:
        print(f"SNR {stats['snr_db']:.3f} dB   θ {stats['theta_deg']:.3f}°   vertex RMS {stats['vertex_rms']:.3e} (of bbox diagonal)")
    return EXIT_OK


def cmd_render(args) -> int:
    from .io import check_output, load_mesh
    from .render import render_meshes

    check_output(args.output, inputs=args.inputs, force=args.force)
    if not str(args.output).lower().endswith(".png"):
        raise UsageError(f"{args.output}: the output must be a .png file")
    if args.title and args.titles:
        raise UsageError("give titles with --title (repeated) or --titles, not both")
    if (args.elev is None) != (args.azim is None):
        raise UsageError("--elev and --azim go together (leave both out for a view that faces the surface)")
    if args.size <= 0 or args.dpi <= 0 or args.size * args.dpi > 20000:
        raise UsageError("--size and --dpi must be positive, and a panel at most 20000 pixels wide")
    ms = [load_mesh(p) for p in args.inputs]
    titles = args.title or (args.titles.split(",") if args.titles else [os.path.basename(p) for p in args.inputs])
    if len(titles) != len(ms):
        raise UsageError(f"{len(titles)} title(s) for {len(ms)} mesh(es)")
    zoom = None if args.zoom is None else ((args.zoom[0], args.zoom[1]), (args.zoom[2], args.zoom[3]))
    render_meshes([(m.vertices, m.faces) for m in ms], args.output, titles=titles, elev=args.elev, azim=args.azim,
                  size=args.size, dpi=args.dpi, zoom=zoom)
    if not args.quiet:
        print(f"{args.output}: {len(ms)} mesh(es)")
    return EXIT_OK


def cmd_demo(args) -> int:
    from .io import json_text

    import time

    from .demo import format_table, run_demo

    t0 = time.perf_counter()
    rows = run_demo(args.output, backend=args.backend, device=args.device, force=args.force)
    if args.json:
        print(json_text(rows))
    else:
        print(format_table(rows))
        print(f"\nwrote PLYs and demo.png to {args.output} in {time.perf_counter() - t0:.1f} s")
    return EXIT_OK


def _lam_floor() -> float:
    """The least λ the automatic parameters choose (``AutoRule.lam_range``)."""
    from .estimate import AUTO_RULE

    return AUTO_RULE.lam_range[0]


def cmd_batch(args) -> int:
    from .io import json_text

    from pathlib import Path

    from .batch import denoise_many, find_meshes

    src = Path(args.input_dir)
    if not src.is_dir():
        raise UsageError(f"{src}: not a directory")
    dst = Path(args.output_dir)
    if dst.resolve() == src.resolve():
        raise UsageError("the output folder must differ from the input folder")
    # an output folder inside the input folder: its outputs and manifest are no inputs
    paths = find_meshes(src, args.pattern, exclude=dst)
    if not paths:
        raise UsageError(f"{src}: no files match {args.pattern!r}")
    noise = None
    if args.noise_impulse_ratio is not None:
        noise = {"impulse_ratio": args.noise_impulse_ratio, "sigma": args.noise_sigma, "amplitude": args.noise_amplitude,
                 "scale": "edge", "seed": args.noise_seed}
    # denoise_many checks the parameters, --workers, the manifest, the folder lock and existing
    # outputs before it connects to --scheduler or starts a LocalCluster (ValueError: exit 2)
    class _PrintNow(list):  # notices (a manifest rebuilt under --force) before the run, not after
        def append(self, msg):
            _notice(msg, args)

    recs = denoise_many(paths, dst, args.scheduler or None, input_root=src, workers=args.workers, noise=noise,
                        force=args.force, notices=_PrintNow(), progress=(not args.quiet) and _stderr_is_terminal(),
                        **_solver_kwargs(args))
    ok = sum(r["status"] == "ok" for r in recs)
    skipped = sum(bool(r.get("skipped")) for r in recs)
    failed = [r for r in recs if r["status"] != "ok"]
    if args.json:
        print(json_text(recs))
    elif not args.quiet:
        print(f"{ok} ok ({skipped} up to date, skipped), {len(failed)} failed; manifest: {dst / 'manifest.json'}")
        for r in failed:
            print(f"  failed: {r['key']}: {r.get('error', '')}")
        for r in recs:
            for msg in r.get("warnings") or ():
                print(f"  warning: {r['key']}: {msg}")
    return EXIT_SOME_FAILED if failed else EXIT_OK


def cmd_bench(args) -> int:
    from pathlib import Path

    from .benchmark import run

    meshes = args.meshes if args.meshes and Path(args.meshes).exists() else None
    run(args.output, quick=args.quick, meshes_dir=meshes, echo=lambda line: print(line, flush=True))
    return EXIT_OK


# --------------------------------------------------------------------------- parser


def _add_denoise(sub) -> None:
    d = sub.add_parser("denoise", help="denoise a mesh file", description="Denoise a mesh (PLY, OBJ, OFF, STL, GLB).")
    d.add_argument("input", help="noisy mesh (PLY, OBJ, OFF, STL, GLB); never overwritten")
    d.add_argument("-o", "--output", required=True, help="output mesh; the format follows the extension")
    _add_solver_options(d)
    d.add_argument("--force", action="store_true", help="overwrite an existing output")
    d.add_argument("--quiet", action="store_true", help="print nothing on success")
    d.add_argument("--json", action="store_true", help="print the result's statistics as strict JSON")
    d.set_defaults(func=cmd_denoise)


def _add_noise(sub) -> None:
    from .noise import DIRECTIONS, SCALES

    n = sub.add_parser("noise", help="add the paper's mixed noise",
                       description="Add mixed Gaussian and impulse noise along the vertex normals (or in every "
                                   "direction, --direction isotropic): each vertex gets, "
                                   "with probability --impulse-ratio, an impulse uniform in ±--amplitude, else a "
                                   "Gaussian N(--mu, --sigma²) displacement; levels are in units of --scale.")
    n.add_argument("input", help="clean mesh (PLY, OBJ, OFF, STL, GLB)")
    n.add_argument("-o", "--output", required=True, help="noisy mesh to write; the format follows the extension")
    n.add_argument("--impulse-ratio", type=_number, default=0.2,
                   help="fraction of vertices, in [0, 1], that get an impulse (default 0.2)")
    n.add_argument("--sigma", type=_number, default=0.2, help="Gaussian σ, in units of --scale (default 0.2)")
    n.add_argument("--mu", type=_number, default=0.0, help="Gaussian mean μ, in units of --scale (default 0)")
    n.add_argument("--amplitude", type=_number, default=1.0,
                   help="impulses are uniform in ±amplitude, in units of --scale (default 1)")
    n.add_argument("--scale", default="edge", choices=SCALES,
                   help="unit of the noise levels: the mean edge length or the bounding-box diagonal (default edge)")
    n.add_argument("--direction", default="normal", choices=DIRECTIONS,
                   help="displace along the vertex normals (the paper's noise), or in every direction: the Gaussian "
                        "part per coordinate, impulses in random directions (default normal)")
    n.add_argument("--seed", type=_seed, default=None,
                   help="non-negative integer seed of the random generator (default: a fresh random draw)")
    n.add_argument("--force", action="store_true", help="overwrite an existing output")
    n.add_argument("--quiet", action="store_true", help="print nothing on success")
    n.set_defaults(func=cmd_noise)


def _add_estimate(sub) -> None:
    e = sub.add_parser("estimate", help="estimate a mesh's noise levels from the mesh alone",
                       description="Estimate the noise of a mesh from its vertex positions alone: the Gaussian level "
                                   "along the normals and per tangent direction, and the fraction and amplitude of "
                                   "outliers, in mean edge lengths. 'warpframe denoise' chooses its parameters from "
                                   "this estimate unless --no-auto.")
    e.add_argument("input", help="mesh (PLY, OBJ, OFF, STL, GLB)")
    e.add_argument("--json", action="store_true", help="print the estimate as strict JSON")
    e.set_defaults(func=cmd_estimate)


def _add_evaluate(sub) -> None:
    e = sub.add_parser("evaluate", help="SNR, θ and vertex error against a ground truth",
                       description="Compare a mesh with its ground truth (same faces, same vertex order): SNR in dB "
                                   "(in the truth's bounding-box frame), θ, the mean angle between corresponding "
                                   "face normals in degrees, and the vertex RMS error relative to the truth's "
                                   "bounding-box diagonal.")
    e.add_argument("input", help="mesh to evaluate")
    e.add_argument("--truth", required=True, help="ground-truth mesh with the same faces")
    e.add_argument("--json", action="store_true",
                   help="print the metrics as strict JSON (an infinite SNR, identical meshes, is null)")
    e.set_defaults(func=cmd_evaluate)


def _add_render(sub) -> None:
    r = sub.add_parser("render", help="flat-shaded PNG of one or more meshes side by side",
                       description="Render one or more meshes side by side, flat-shaded, into a PNG file.")
    r.add_argument("inputs", nargs="+", help="meshes to render, left to right")
    r.add_argument("-o", "--output", required=True, help="the PNG file to write")
    r.add_argument("--title", action="append", default=None, metavar="TEXT",
                   help="title of the next mesh, any text (repeat once per mesh; default: the file names)")
    r.add_argument("--titles", default=None, help="comma-separated titles, one per mesh (use --title for titles with commas)")
    r.add_argument("--elev", type=_number, default=None,
                   help="camera elevation in degrees, with --azim (default: a view that faces the surface)")
    r.add_argument("--azim", type=_number, default=None, help="camera azimuth in degrees, with --elev")
    r.add_argument("--size", type=_number, default=4.0, help="panel size in inches (default 4)")
    r.add_argument("--dpi", type=int, default=110, help="resolution in dots per inch (default 110)")
    r.add_argument("--zoom", type=_number, nargs=4, default=None, metavar=("X0", "X1", "Y0", "Y1"),
                   help="show only this window of the screen, in the first mesh's normalised frame (the mesh "
                        "spans about -0.5..0.5); every panel shares that frame, so zoomed panels line up")
    r.add_argument("--force", action="store_true", help="overwrite an existing output")
    r.add_argument("--quiet", action="store_true", help="print nothing on success")
    r.set_defaults(func=cmd_render)


def _add_demo(sub) -> None:
    from .options import BACKEND_CHOICES

    m = sub.add_parser("demo", help="run the built-in demo (no input files needed)",
                       description="Add mixed noise to two procedural meshes (the paper's Ω1 and a CAD part), denoise "
                                   "them with warpframe and with trimesh's Taubin filter, print SNR, θ and times, and "
                                   "write the PLYs and a picture (demo.png) into a folder.")
    m.add_argument("-o", "--output", default="warpframe_demo", help="output folder (default: warpframe_demo)")
    m.add_argument("--backend", default="auto", choices=BACKEND_CHOICES, help="backend (default auto)")
    m.add_argument("--device", type=_device, default=None, help="'cpu', 'cuda:0', or an OpenCL device index/name")
    m.add_argument("--force", action="store_true", help="overwrite the demo's files in the folder")
    m.add_argument("--json", action="store_true", help="print the table as strict JSON")
    m.set_defaults(func=cmd_demo)


def _add_batch(sub) -> None:
    t = sub.add_parser("batch", help="denoise a folder of meshes as Dask tasks",
                       description="Denoise every mesh under INPUT_DIR into OUTPUT_DIR (same relative paths), as Dask "
                                   "tasks on a LocalCluster or an existing cluster. Resumable through OUTPUT_DIR/manifest.json. "
                                   "Exit status 3 when some meshes failed.")
    t.add_argument("input_dir", help="folder searched recursively for meshes")
    t.add_argument("output_dir", help="folder for the outputs and manifest.json (its own outputs are never inputs)")
    t.add_argument("--pattern", default="*.ply", help="glob for the mesh files, searched recursively (default *.ply)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    g.add_argument("--workers", type=int, default=2, help="worker processes of the LocalCluster (default 2)")
    _add_solver_options(t)
    t.add_argument("--noise-impulse-ratio", type=float, default=None, help="synthetic study: add mixed noise first")
    t.add_argument("--noise-sigma", type=float, default=0.2, help="with --noise-impulse-ratio: Gaussian σ in edge lengths (default 0.2)")
    t.add_argument("--noise-amplitude", type=float, default=1.0,
                   help="with --noise-impulse-ratio: impulses uniform in ±amplitude edge lengths (default 1)")
    t.add_argument("--noise-seed", type=int, default=0, help="with --noise-impulse-ratio: the noise's seed (default 0)")
    t.add_argument("--force", action="store_true",
                   help="overwrite files in OUTPUT_DIR that are not this batch's recorded outputs, and rebuild a "
                        "manifest.json that is not a warpframe manifest")
    t.add_argument("--quiet", action="store_true", help="print nothing but errors")
    t.add_argument("--json", action="store_true", help="print the manifest records as strict JSON")
    t.set_defaults(func=cmd_batch)


def _add_bench(sub) -> None:
    b = sub.add_parser("bench", help="throughput benchmark of every available backend",
                       description="Measure every available backend side by side (analysis, adjoint, APG iteration, "
                                   "fixed-iteration denoise, memory, vertex ordering, kernel compile times, σ "
                                   "schedules) with bandwidth baselines from the same run; writes JSON, Markdown "
                                   "and a PNG plot. --quick is a small smoke run of under a minute.")
    b.add_argument("-o", "--output", default="bench_results", help="folder for the JSON, Markdown and PNG results")
    b.add_argument("--quick", action="store_true",
                   help="small meshes and few repeats only; no compile-time or σ-schedule study")
    b.add_argument("--meshes", default=os.environ.get("WARPFRAME_MESHES", "../shared/meshes"),
                   help="the shared mesh collection (optional; default $WARPFRAME_MESHES or ../shared/meshes)")
    b.set_defaults(func=cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="warpframe", description="Feature-preserving denoising of meshes under mixed Gaussian and impulse noise.")
    p.add_argument("--version", action="version", version=f"warpframe {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND",
                           help="one of the commands below ('warpframe COMMAND --help' for its options)")
    _add_denoise(sub)
    _add_noise(sub)
    _add_estimate(sub)
    _add_evaluate(sub)
    _add_render(sub)
    _add_demo(sub)
    _add_batch(sub)
    _add_bench(sub)
    return p


class _InterruptGuard:
    """Ctrl-C for the CLI: SIGINT raises KeyboardInterrupt at once, except while the main thread
    is inside an ``import``, where it is recorded and raised as soon as the outermost import
    returns. trimesh wraps its optional imports in ``except BaseException`` (``trimesh/__init__``,
    ``base.py``, ``exchange/*``, ...), so a KeyboardInterrupt raised inside one of them would be
    swallowed and the run would go on to write its output.

    A process that starts with SIGINT ignored (a non-interactive shell's ``command &``, ``nohup``)
    keeps ignoring it, as Python does: the guard then changes nothing."""

    def __init__(self):
        self.depth = 0
        self.pending = False
        self.interrupted = False  # any SIGINT seen, even one a library swallowed
        self.finishing = False  # reporting an interrupt: further SIGINTs change nothing

    def _on_sigint(self, signum, frame):
        self.interrupted = True
        if self.finishing:
            return
        if self.depth:
            self.pending = True
            return
        raise KeyboardInterrupt

    def _import(self, *args, **kwargs):
        if threading.current_thread() is not threading.main_thread():
            return self._real_import(*args, **kwargs)
        self.depth += 1
        try:
            return self._real_import(*args, **kwargs)
        finally:
            self.depth -= 1
            if not self.depth and self.pending and not self.finishing:
                self.pending = False
                raise KeyboardInterrupt  # noqa: B012 - the interrupt takes precedence

    def __enter__(self):
        # signal handlers can only be set from the main thread; an ignored SIGINT stays ignored
        self.active = (threading.current_thread() is threading.main_thread()
                       and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN)
        if self.active:
            self._real_import = builtins.__import__
            self._old_handler = signal.signal(signal.SIGINT, self._on_sigint)
            builtins.__import__ = self._import
        return self

    def __exit__(self, *exc):
        if self.active:
            builtins.__import__ = self._real_import
            signal.signal(signal.SIGINT, self._old_handler)
        return False


#: Loggers of the libraries behind the CLI, held at ERROR while it runs (their warnings are not
#: the user's business; WARPFRAME_VERBOSE=1 shows them).
_LIBRARY_LOGGERS = ("distributed", "tornado", "bokeh", "matplotlib", "trimesh", "PIL", "numba", "warp")
#: The same for processes the CLI starts (Dask workers): no Python warnings, distributed's log
#: records from CRITICAL up.
_QUIET_ENV = {
    "PYTHONWARNINGS": "ignore",
    "DASK_DISTRIBUTED__LOGGING": "{'distributed': 'critical', 'distributed.client': 'critical', "
                                 "'distributed.gc': 'critical', 'bokeh': 'critical', 'tornado': 'critical'}",
}


@contextlib.contextmanager
def _quiet_libraries():
    """Keep third-party warnings and log records (NumPy's RuntimeWarnings, trimesh's loader
    warnings, matplotlib's cache notices, distributed's logging) off stderr, so that the CLI's
    own lines are all there is; everything is restored afterwards. WARPFRAME_VERBOSE=1 keeps them."""
    if os.environ.get("WARPFRAME_VERBOSE"):
        yield
        return
    root = logging.getLogger()
    null = logging.NullHandler()  # a handler on the root: no "last resort" printing of records
    levels = {name: logging.getLogger(name).level for name in _LIBRARY_LOGGERS}
    env = {k: os.environ.get(k) for k in _QUIET_ENV}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        root.addHandler(null)
        for name in _LIBRARY_LOGGERS:
            logging.getLogger(name).setLevel(logging.ERROR)
        for k, v in _QUIET_ENV.items():
            os.environ.setdefault(k, v)
        try:
            yield
        finally:
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            for name, level in levels.items():
                logging.getLogger(name).setLevel(level)
            root.removeHandler(null)


@contextlib.contextmanager
def _native_stderr_held():
    """Native libraries write to file descriptor 2 directly, past ``sys.stderr``: PoCL's
    in-process compiler, interrupted in a system call by Ctrl-C, prints clang's ``1 error
    generated.``. While the CLI runs, descriptor 2 points at an unlinked temporary file, which is
    dropped afterwards, and ``sys.stderr`` writes to the real stream through a duplicate of it, so
    the CLI's own lines are still all there is. WARPFRAME_VERBOSE=1 keeps native output."""
    if os.environ.get("WARPFRAME_VERBOSE"):
        yield
        return
    try:
        sys.stderr.flush()
        rebind = sys.stderr.fileno() == 2  # a real stream on fd 2 (not a test's capture object)
    except (AttributeError, OSError, ValueError):
        rebind = False
    try:
        real = os.dup(2)
    except OSError:  # no descriptor 2 (stderr closed): nothing to hold
        yield
        return
    hold = tempfile.TemporaryFile()
    os.dup2(hold.fileno(), 2)
    old = sys.stderr
    if rebind:
        sys.stderr = open(real, "w", buffering=1, encoding=old.encoding, errors=old.errors, closefd=False)
    try:
        yield
    finally:
        if rebind:
            sys.stderr.flush()
            sys.stderr.close()
            sys.stderr = old
        os.dup2(real, 2)
        os.close(real)
        hold.close()


def _stderr_is_terminal() -> bool:
    """Whether stderr is a terminal (progress bars go there); False when it is closed."""
    return sys.stderr is not None and sys.stderr.isatty()


def _first_line(exc) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def main(argv=None) -> int:
    guard = _InterruptGuard()
    try:  # around the context managers too: a SIGINT may land while they set up or restore
        with guard, _quiet_libraries(), _native_stderr_held():
            code = _run(argv)
            if guard.interrupted:  # a library swallowed the KeyboardInterrupt: still an interrupt
                raise KeyboardInterrupt
            return code
    except KeyboardInterrupt:
        guard.finishing = True
        with contextlib.suppress(ValueError):  # the guard's handler is gone: a second Ctrl-C changes nothing
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("warpframe: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT


def _run(argv) -> int:
    """Parse and run one command; every error becomes one line on stderr and an exit status."""
    from .io import MeshFileError
    from .solver import DivergenceError

    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # the command's own help lists what it takes
            raise UsageError(f"unrecognized arguments: {' '.join(extra)} (see 'warpframe {args.command} --help')")
        return int(args.func(args))
    except UsageError as exc:
        print(f"warpframe: error: {_first_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (MeshFileError, ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        print(f"warpframe: error: {_first_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except DivergenceError as exc:
        print(f"warpframe: error: {_first_line(exc)}", file=sys.stderr)
        return EXIT_INTERNAL
    except OSError as exc:
        print(f"warpframe: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit:
        raise
    except Exception as exc:  # noqa: BLE001
        if os.environ.get("WARPFRAME_DEBUG"):
            raise
        print(f"warpframe: internal error: {type(exc).__name__}: {_first_line(exc)}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
