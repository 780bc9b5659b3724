"""The ``warpframe`` command line.

Every bad input is one line on stderr and exit status 2; an interrupt exits 130 and leaves no
partial output; status 1 is kept for internal errors. Outputs are written atomically and never
over an input, nor over an existing file without ``--force``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_SOME_FAILED, EXIT_INTERRUPT = 0, 1, 2, 3, 130


class UsageError(Exception):
    """A problem with the command line or its inputs (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _number(s: str) -> float:
    """A float from the command line; its range is checked by the API, which names the parameter."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {s!r}") from None
    return v


def _device(s: str):
    return int(s) if s.isdigit() else s


def _add_solver_options(p):
    from .options import (BACKEND_CHOICES, DISPLACEMENTS, DTYPE_CHOICES, FIDELITIES, GROUPS, PAPER, SCHEDULES,
                          SURFACE, Options)

    o = Options()
    g = p.add_argument_group("model and solver")
    g.add_argument("--lam", type=_number, default=None,
                   help=f"quadratic fidelity weight λ (default {SURFACE.lam:g} for l1+l2, else {PAPER.lam:g})")
    g.add_argument("--nu", type=_number, default=None,
                   help="regulariser weight ν (default " + ", ".join(f"{v:g} for {k}" for k, v in SURFACE.nu.items()) + ")")
    g.add_argument("--fidelity", default=o.fidelity, choices=FIDELITIES)
    g.add_argument("--group", default=o.group, choices=GROUPS)
    g.add_argument("--odd-weight", type=_number, default=None,
                   help=f"weight in [0, 1] of the first-difference (odd) high-pass rows; 1 is the paper's model "
                        f"(default {SURFACE.odd_weight:g})")
    g.add_argument("--polish", type=int, default=None, help=f"Taubin iterations after the solve (default {SURFACE.polish})")
    g.add_argument("--sharpness", type=_number, default=None,
                   help="exponent p of the polish's neighbour weights max(n_i.n_j, 0)^p; 0 is uniform "
                        f"(default {SURFACE.sharpness:g})")
    g.add_argument("--displacement", default=None, choices=DISPLACEMENTS,
                   help="'normal': vertices move only along the denoised normals, keeping the input's sampling "
                        f"(default {SURFACE.displacement})")
    g.add_argument("--backend", default=o.backend, choices=BACKEND_CHOICES)
    g.add_argument("--device", type=_device, default=None, help="'cpu', 'cuda:0', or an OpenCL device index/name")
    g.add_argument("--dtype", default=None, choices=DTYPE_CHOICES,
                   help="working precision of the fast backends (default float32)")
    g.add_argument("--tol", type=_number, default=o.tol, help=f"RMS constraint residual to stop at (default {o.tol:g})")
    g.add_argument("--max-outer", type=int, default=o.max_outer,
                   help=f"maximum outer (ALM) iterations (default {o.max_outer})")
    g.add_argument("--inner-iters", type=int, default=None,
                   help=f"APG iterations per outer iteration (default {SCHEDULES[o.schedule].inner_iters})")
    g.add_argument("--schedule", default=o.schedule, choices=tuple(SCHEDULES), help="σ schedule")


#: The command-line options that are fields of warpframe.Options.
_OPTION_ARGS = ("lam", "nu", "fidelity", "group", "odd_weight", "polish", "sharpness", "displacement", "backend",
                "device", "dtype", "tol", "max_outer", "inner_iters", "schedule")


def _solver_kwargs(args) -> dict:
    """The Options overrides the command line gives (None: the measured default)."""
    return {name: getattr(args, name) for name in _OPTION_ARGS if getattr(args, name) is not None}


def _notice(msg: str, args) -> None:
    if not getattr(args, "quiet", False):
        print(f"warpframe: note: {msg}", file=sys.stderr)


# --------------------------------------------------------------------------- subcommands


def cmd_denoise(args) -> int:
    from .api import denoise_mesh
    from .io import check_output, load_mesh, save_mesh

    check_output(args.output, inputs=[args.input], force=args.force)
    notices: list[str] = []
    mesh = load_mesh(args.input, notices=notices)
    for n in notices:
        _notice(n, args)
    progress = (not args.quiet) and sys.stderr.isatty()
    out, res = denoise_mesh(mesh, progress=progress, return_result=True, **_solver_kwargs(args))
    save_mesh(out, args.output, inputs=[args.input], force=args.force)
    stats = {"input": str(args.input), "output": str(args.output), "vertices": len(mesh.vertices),
             "faces": len(mesh.faces), **res.stats()}
    if args.json:
        print(json.dumps(stats, indent=2))
    elif not args.quiet:
        print(f"{args.output}: {stats['vertices']} vertices, {res.outer_iterations} outer iterations, "
              f"{'converged' if res.converged else 'not converged'}, {res.seconds:.2f} s ({res.backend} on {res.device})")
    return EXIT_OK


def cmd_noise(args) -> int:
    from .io import check_output, load_mesh, save_mesh
    from .noise import add_mixed_noise

    check_output(args.output, inputs=[args.input], force=args.force)
    mesh = load_mesh(args.input)
    noisy, mask = add_mixed_noise(mesh.vertices, mesh.faces, impulse_ratio=args.impulse_ratio, sigma=args.sigma,
                                  mu=args.mu, amplitude=args.amplitude, scale=args.scale, seed=args.seed)
    out = mesh.copy()
    out.vertices = noisy
    save_mesh(out, args.output, inputs=[args.input], force=args.force)
    if not args.quiet:
        print(f"{args.output}: {len(noisy)} vertices, {int(mask.sum())} impulses")
    return EXIT_OK


def cmd_evaluate(args) -> int:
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
    if args.json:
        print(json.dumps(stats, indent=2))
    else:
        print(f"SNR {stats['snr_db']:.3f} dB   θ {stats['theta_deg']:.3f}°   vertex RMS {stats['vertex_rms']:.3e} (of bbox diagonal)")
    return EXIT_OK


def cmd_render(args) -> int:
    from .io import check_output, load_mesh
    from .render import render_meshes

    check_output(args.output, inputs=args.inputs, force=args.force)
    if not str(args.output).lower().endswith(".png"):
        raise UsageError(f"{args.output}: the output must be a .png file")
    ms = [load_mesh(p) for p in args.inputs]
    titles = args.titles.split(",") if args.titles else [os.path.basename(p) for p in args.inputs]
    if len(titles) != len(ms):
        raise UsageError(f"--titles has {len(titles)} entries for {len(ms)} meshes")
    render_meshes([(m.vertices, m.faces) for m in ms], args.output, titles=titles, elev=args.elev, azim=args.azim)
    if not args.quiet:
        print(f"{args.output}: {len(ms)} mesh(es)")
    return EXIT_OK


def cmd_demo(args) -> int:
    import time

    from .demo import format_table, run_demo

    t0 = time.perf_counter()
    rows = run_demo(args.output, backend=args.backend, device=args.device, force=args.force)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table(rows))
        print(f"\nwrote PLYs and demo.png to {args.output} in {time.perf_counter() - t0:.1f} s")
    return EXIT_OK


def cmd_batch(args) -> int:
    from pathlib import Path

    from .batch import denoise_many, find_meshes

    src = Path(args.input_dir)
    if not src.is_dir():
        raise UsageError(f"{src}: not a directory")
    dst = Path(args.output_dir)
    if dst.resolve() == src.resolve():
        raise UsageError("the output folder must differ from the input folder")
    paths = find_meshes(src, args.pattern)
    if not paths:
        raise UsageError(f"{src}: no files match {args.pattern!r}")
    noise = None
    if args.noise_impulse_ratio is not None:
        noise = {"impulse_ratio": args.noise_impulse_ratio, "sigma": args.noise_sigma, "amplitude": args.noise_amplitude,
                 "scale": "edge", "seed": args.noise_seed}
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
    kw = _solver_kwargs(args)
    try:
        recs = denoise_many(paths, dst, client, input_root=src, workers=args.workers, noise=noise,
                            progress=(not args.quiet) and sys.stderr.isatty(), **kw)
    finally:
        if client is not None:
            client.close()
    ok = sum(r["status"] == "ok" for r in recs)
    skipped = sum(bool(r.get("skipped")) for r in recs)
    failed = [r for r in recs if r["status"] != "ok"]
    if args.json:
        print(json.dumps(recs, indent=2, default=float))
    elif not args.quiet:
        print(f"{ok} ok ({skipped} up to date, skipped), {len(failed)} failed; manifest: {dst / 'manifest.json'}")
        for r in failed:
            print(f"  failed: {r['key']}: {r.get('error', '')}")
    return EXIT_SOME_FAILED if failed else EXIT_OK


def cmd_bench(args) -> int:
    from pathlib import Path

    from .benchmark import run

    meshes = args.meshes if args.meshes and Path(args.meshes).exists() else None
    run(args.output, quick=args.quick, meshes_dir=meshes)
    return EXIT_OK


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    from .noise import SCALES
    from .options import BACKEND_CHOICES

    p = _Parser(prog="warpframe", description="Feature-preserving denoising of meshes under mixed Gaussian and impulse noise.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("denoise", help="denoise a mesh file", description="Denoise a mesh (PLY, OBJ, OFF, STL, GLB).")
    d.add_argument("input")
    d.add_argument("-o", "--output", required=True, help="output mesh; the format follows the extension")
    _add_solver_options(d)
    d.add_argument("--force", action="store_true", help="overwrite an existing output")
    d.add_argument("--quiet", action="store_true")
    d.add_argument("--json", action="store_true", help="print the result's statistics as JSON")
    d.set_defaults(func=cmd_denoise)

    n = sub.add_parser("noise", help="add the paper's mixed noise", description="Add mixed Gaussian and impulse noise along the normals.")
    n.add_argument("input")
    n.add_argument("-o", "--output", required=True)
    n.add_argument("--impulse-ratio", type=float, default=0.2)
    n.add_argument("--sigma", type=float, default=0.2, help="Gaussian σ, in units of --scale")
    n.add_argument("--mu", type=float, default=0.0)
    n.add_argument("--amplitude", type=float, default=1.0, help="impulses are uniform in ±amplitude")
    n.add_argument("--scale", default="edge", choices=SCALES)
    n.add_argument("--seed", type=int, default=None)
    n.add_argument("--force", action="store_true")
    n.add_argument("--quiet", action="store_true")
    n.set_defaults(func=cmd_noise)

    e = sub.add_parser("evaluate", help="SNR, θ and vertex error against a ground truth")
    e.add_argument("input")
    e.add_argument("--truth", required=True)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_evaluate)

    r = sub.add_parser("render", help="flat-shaded PNG of one or more meshes side by side")
    r.add_argument("inputs", nargs="+")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--titles", default=None, help="comma-separated titles")
    r.add_argument("--elev", type=float, default=20.0)
    r.add_argument("--azim", type=float, default=-60.0)
    r.add_argument("--force", action="store_true")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_render)

    m = sub.add_parser("demo", help="run the built-in demo (no input files needed)")
    m.add_argument("-o", "--output", default="warpframe_demo", help="output folder (default: warpframe_demo)")
    m.add_argument("--backend", default="auto", choices=BACKEND_CHOICES)
    m.add_argument("--device", type=_device, default=None)
    m.add_argument("--force", action="store_true", help="overwrite the demo's files in the folder")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_demo)

    t = sub.add_parser("batch", help="denoise a folder of meshes as Dask tasks",
                       description="Denoise every mesh under INPUT_DIR into OUTPUT_DIR (same relative paths), as Dask "
                                   "tasks on a LocalCluster or an existing cluster. Resumable through OUTPUT_DIR/manifest.json. "
                                   "Exit status 3 when some meshes failed.")
    t.add_argument("input_dir")
    t.add_argument("output_dir")
    t.add_argument("--pattern", default="*.ply", help="glob for the mesh files, searched recursively (default *.ply)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    g.add_argument("--workers", type=int, default=2, help="worker processes of the LocalCluster (default 2)")
    _add_solver_options(t)
    t.add_argument("--noise-impulse-ratio", type=float, default=None, help="synthetic study: add mixed noise first")
    t.add_argument("--noise-sigma", type=float, default=0.2)
    t.add_argument("--noise-amplitude", type=float, default=1.0)
    t.add_argument("--noise-seed", type=int, default=0)
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_batch)

    b = sub.add_parser("bench", help="throughput benchmark of every available backend")
    b.add_argument("-o", "--output", default="bench_results", help="folder for the JSON, Markdown and PNG results")
    b.add_argument("--quick", action="store_true", help="small sizes only")
    b.add_argument("--meshes", default=os.environ.get("WARPFRAME_MESHES", "../shared/meshes"),
                   help="the shared mesh collection (optional)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    from .io import MeshFileError
    from .solver import DivergenceError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.func(args))
    except KeyboardInterrupt:
        print("warpframe: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except UsageError as exc:
        print(f"warpframe: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_USAGE
    except (MeshFileError, ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        print(f"warpframe: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return EXIT_USAGE
    except DivergenceError as exc:
        print(f"warpframe: error: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except OSError as exc:
        print(f"warpframe: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit:
        raise
    except Exception as exc:  # noqa: BLE001
        if os.environ.get("WARPFRAME_DEBUG"):
            raise
        print(f"warpframe: internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
