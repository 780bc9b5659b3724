"""Batch denoising of whole collections as Dask tasks (``dask.distributed``).

Each mesh is one task: load, (optionally) add synthetic noise, denoise, write the output
atomically under the same relative path. A manifest (``OUTPUT_DIR/manifest.json``, rewritten
atomically after every finished mesh) records status, time, statistics, errors, the resolved
parameters (solver options and noise settings) and the SHA-256 of the input and of the output,
so a batch can be resumed: a rerun skips every mesh whose output is still the one recorded and
whose input hash and parameters still match the record. The meshes a batch is about to denoise
are recorded as ``pending`` before any task runs, so that a batch stopped by Ctrl-C or a crash
knows the outputs it left as its own and a rerun redoes them without ``force``. One bad mesh is recorded as failed
and does not stop the batch; a task whose worker dies is retried by Dask (``retries``). The
warnings a mesh raises (a mesh too small to read, which comes back as it was) and the notices
of its load and save (polygons triangulated, what the output format cannot hold) are its
record's ``warnings``, not lines on a worker's stderr (caught per task: on workers of one thread
each, as ``local_cluster`` starts them, since Python's warning filters are per process).

Everything that can be checked before any work starts is checked before a cluster starts, and
refused with a ``ValueError``/``TypeError`` (the CLI: one line, exit 2): the solver and noise
parameters, ``workers`` and ``retries``, an output that would overwrite an input, a malformed
manifest, a folder that another batch is writing into (``OUTPUT_DIR/.warpframe-batch.lock``,
created atomically with ``O_EXCL`` and removed at the end), and existing files in the output
folder that are not this batch's own recorded outputs (unless ``force``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import socket
import time
import warnings
from pathlib import Path

MANIFEST = "manifest.json"
#: The status of a mesh that a batch has started on and not finished: recorded before any task
#: runs, so that a batch stopped by Ctrl-C or a crash knows its half-done outputs as its own.
PENDING = "pending"
#: Held (created with O_EXCL) while a batch writes into a folder.
LOCK = ".warpframe-batch.lock"


class BatchError(ValueError):
    """A batch that cannot start: a bad manifest, a locked folder, files it would overwrite."""


class ManifestError(BatchError):
    """``manifest.json`` exists but is not a warpframe manifest."""

    def __init__(self, path, why: str):
        self.path, self.why = Path(path), why
        super().__init__(f"{path} is not a warpframe manifest ({why}); move it away or pass --force")


class FolderLockedError(BatchError):
    """Another batch holds the output folder's lock."""


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _inside(path: Path, folder: Path) -> bool:
    """``path`` is ``folder`` or lies under it (both resolved)."""
    return path == folder or folder in path.parents


def find_meshes(input_dir, pattern: str = "*.ply", *, exclude=None) -> list[Path]:
    """The files under ``input_dir`` that match ``pattern`` (recursively), sorted. The pattern is
    relative and has no ``..``: every file it finds is under ``input_dir`` (and so is its output
    under the output folder).

    ``exclude`` (a folder, or several) is left out of the search: pass the output folder, so
    that an output folder inside the input folder never has its outputs (or its manifest)
    denoised again. A folder that contains ``input_dir`` itself excludes nothing.
    """
    root = Path(input_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    parts = Path(pattern).parts
    if Path(pattern).is_absolute() or ".." in parts:
        raise ValueError(f"pattern {pattern!r} must stay inside {root}: a relative pattern without '..' "
                         "(for example '*.ply' or 'scans/*.obj')")
    if exclude is None:
        exclude = []
    elif isinstance(exclude, (str, os.PathLike)):
        exclude = [exclude]
    rroot = root.resolve()
    skip = [e for e in (Path(x).resolve() for x in exclude) if not _inside(rroot, e)]
    return sorted(p for p in root.rglob(pattern)
                  if p.is_file() and not any(_inside(p.resolve(), e) for e in skip))


def local_cluster(workers: int = 1, **kwargs):
    """A ``LocalCluster`` of ``workers`` single-threaded worker processes that binds no fixed
    port: the scheduler on a free port (``scheduler_port=0``) and, since its HTTP server (health
    and metrics routes) starts even without a dashboard and would otherwise try Dask's 8787
    (and warn when that is taken), its HTTP server on a free port of 127.0.0.1 too."""
    from distributed import LocalCluster

    kw = dict(n_workers=workers, threads_per_worker=1, processes=True, scheduler_port=0, dashboard_address=None,
              worker_dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    kw.update(kwargs)
    return LocalCluster(**kw)


def process_one(src: str, dst: str, denoise_kwargs: dict, noise: dict | None = None) -> dict:
    """Denoise one mesh file into ``dst``; never raises: failures come back as records."""
    from .api import denoise_mesh
    from .io import dropped_on_save, load_mesh, save_mesh

    t0 = time.perf_counter()
    rec = {"input": src, "output": dst, "input_sha256": None, "warnings": []}
    try:
        rec["input_sha256"] = file_sha256(src)
        notices = []
        mesh = load_mesh(src, notices=notices)
        truth = None
        if noise:
            from .noise import add_mixed_noise

            truth = mesh.vertices.copy()
            noisy, _ = add_mixed_noise(mesh.vertices, mesh.faces, **noise)
            mesh = mesh.copy()
            mesh.vertices = noisy
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out, res = denoise_mesh(mesh, return_result=True, **denoise_kwargs)
        notices += [str(w.message).splitlines()[0] for w in caught] + dropped_on_save(out, dst)
        rec["warnings"] = list(dict.fromkeys(notices))
        Path(dst).parent.mkdir(parents=True, exist_ok=True)
        save_mesh(out, dst, inputs=[src], force=True)
        rec.update(status="ok", stats=res.stats(), vertices=len(mesh.vertices), output_sha256=file_sha256(dst))
        if truth is not None:
            from .metrics import normal_error, snr

            rec.update(snr_before=snr(mesh.vertices, truth), snr_after=snr(out.vertices, truth),
                       theta_before=normal_error(mesh.vertices, mesh.faces, truth),
                       theta_after=normal_error(out.vertices, mesh.faces, truth))
    except Exception as exc:  # noqa: BLE001 - one bad mesh must not stop the batch
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        rec.update(status="failed", error=f"{type(exc).__name__}: {msg}")
    rec["seconds"] = time.perf_counter() - t0
    return rec


# --------------------------------------------------------------------------- parameters


def _jsonable(v):
    """``v`` as plain JSON (non-finite floats as strings, so the manifest stays standard JSON)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iu"):
        return int(v)
    if isinstance(v, float) or hasattr(v, "dtype"):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    return str(v)


def _check_noise(noise: dict) -> dict:
    """Validate the noise keywords through :func:`warpframe.add_mixed_noise` itself (on one
    triangle) and return them with every default filled in, as recorded in the manifest."""
    import numpy as np

    from .noise import add_mixed_noise

    if not isinstance(noise, dict):
        raise TypeError(f"Expected a dict of add_mixed_noise keywords for 'noise', but got {type(noise).__name__}.")
    seed = noise.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
        raise TypeError(f"Expected an integer or None for the noise 'seed' of a batch (it is recorded in the manifest), "
                        f"but got {type(seed).__name__}.")
    add_mixed_noise(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([[0, 1, 2]]), **noise)
    full = {"impulse_ratio": None, "sigma": None, "mu": 0.0, "amplitude": None, "scale": "edge", "seed": None, **noise}
    for k in ("impulse_ratio", "sigma", "mu", "amplitude"):
        full[k] = float(full[k])
    if not math.isfinite(full["mu"]):
        raise ValueError(f"'mu' must be a finite number, got {noise['mu']!r}.")
    return _jsonable(full)


def resolve_params(denoise_kwargs: dict, noise: dict | None = None) -> dict:
    """The parameters of a batch as recorded in each manifest record: every solver option
    resolved for surfaces (:meth:`warpframe.Options.resolve`, which checks each value and names
    a bad one) and the noise settings (checked by :func:`warpframe.add_mixed_noise`), or None."""
    from .options import AUTO_FIELDS, Options

    kw = dict(denoise_kwargs)
    base = kw.pop("options", None)
    if base is None:
        base = Options()
    elif not isinstance(base, Options):
        raise TypeError(f"Expected a warpframe.Options for 'options', but got {type(base).__name__}.")
    given = base.replace(**kw)
    opts = given.resolve("surface")
    # the fields that each mesh's noise estimate will choose are recorded as "auto"
    chosen = {k for k in AUTO_FIELDS if getattr(given, k) is None} if given.automatic("surface") else set()
    solver = {}
    for f in dataclasses.fields(opts):
        v = getattr(opts, f.name)
        if f.name == "inner_iters":  # resolved into the schedule
            continue
        if f.name == "schedule":
            v = dataclasses.asdict(v)
        elif f.name == "dtype" and v is not None:
            import numpy as np

            try:
                v = np.dtype(v).name
            except TypeError:
                raise TypeError(f"Expected a dtype name for 'dtype', but got {v!r}.") from None
        solver[f.name] = "auto" if f.name in chosen else v
    return _jsonable({"solver": solver, "noise": None if noise is None else _check_noise(noise)})


# --------------------------------------------------------------------------- manifest and lock


def load_manifest(out_dir) -> dict:
    """The records of ``OUT_DIR/manifest.json`` by key ({} when there is none).

    Raises
    ------
    ManifestError
        The file exists but is not a warpframe manifest (invalid JSON, not an object with a
        ``meshes`` list of records that each have a ``key``).
    """
    p = Path(out_dir) / MANIFEST
    if not p.exists():
        return {}

    def bad(why):
        return ManifestError(p, why)

    text = p.read_text(encoding="utf-8", errors="replace")
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise bad(f"invalid JSON: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise bad(f"a JSON {type(data).__name__ if data is not None else 'null'}, not an object")
    meshes = data.get("meshes")
    if not isinstance(meshes, list):
        raise bad("no 'meshes' list")
    out = {}
    for i, r in enumerate(meshes):
        if not isinstance(r, dict) or not isinstance(r.get("key"), str):
            raise bad(f"entry {i} is not a record with a 'key'")
        out[r["key"]] = r
    return out


def write_manifest(out_dir, records: dict) -> None:
    from .io import atomic_write, json_text

    data = {"meshes": sorted(records.values(), key=lambda r: r["key"])}
    with atomic_write(Path(out_dir) / MANIFEST, "w") as fh:
        fh.write(json_text(data))


def _holder(lock: Path) -> str:
    try:
        info = json.loads(lock.read_text())
        pid, host, since = int(info["pid"]), str(info["host"]), str(info.get("started", "?"))
    except (OSError, ValueError, KeyError, TypeError):
        return "holder unknown"
    gone = ""
    if host == socket.gethostname():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            gone = ", which is no longer running"
        except OSError:
            pass
    return f"pid {pid} on {host} since {since}{gone}"


@contextlib.contextmanager
def folder_lock(out_dir):
    """Hold ``OUT_DIR/.warpframe-batch.lock`` (created atomically with ``O_EXCL``) while a
    batch writes into the folder; a second batch gets a :class:`FolderLockedError`."""
    lock = Path(out_dir) / LOCK
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        raise FolderLockedError(f"{lock}: another batch is writing into {Path(out_dir)} ({_holder(lock)}); "
                                "if no batch is running there, remove this lock file") from None
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump({"pid": os.getpid(), "host": socket.gethostname(),
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S")}, fh)
        yield lock
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)


def _is_own(rec: dict | None, dst: Path) -> bool:
    """``dst`` is the output this batch recorded (manifests before output hashes: status ok), or
    one it was about to write when it stopped (status pending: written before the batch ended,
    or not at all)."""
    if rec and rec.get("status") == PENDING:
        return True
    if not rec or rec.get("status") != "ok" or not dst.is_file():
        return False
    return "output_sha256" not in rec or rec["output_sha256"] == file_sha256(dst)


def _is_current(rec: dict, src: Path, params: dict) -> bool:
    """An own output (:func:`_is_own`) is up to date when the input's hash AND the resolved
    parameters are those recorded."""
    return rec.get("params") == params and rec.get("input_sha256") == file_sha256(src)


# --------------------------------------------------------------------------- the driver


def denoise_many(paths, out_dir, client=None, *, input_root=None, workers: int = 2, retries: int = 2,
                 noise: dict | None = None, progress: bool = False, force: bool = False,
                 notices: list | None = None, **denoise_kwargs) -> list[dict]:
    """Denoise many mesh files as Dask tasks and return the manifest records.

    Parameters
    ----------
    paths : list of path
        Mesh files (none of them inside ``out_dir``: see :func:`find_meshes`'s ``exclude``).
    out_dir : path
        Outputs keep their path relative to ``input_root`` (default: the paths' common folder).
    client : distributed.Client or str, optional
        An existing client, or a scheduler's address (connected to, then closed); otherwise a
        ``LocalCluster`` with ``workers`` single-threaded worker processes is started and closed
        (:func:`local_cluster`: no fixed port).
    workers : int ≥ 1
    retries : int ≥ 0
        How often Dask retries a task whose worker died.
    noise : dict, optional
        Keywords of :func:`warpframe.add_mixed_noise`: add synthetic noise first and record SNR
        and θ against the file's own vertices. ``seed`` must be an integer or None.
    force : bool
        Overwrite existing files in ``out_dir`` that are not this batch's own recorded outputs,
        and rebuild a manifest that is not a warpframe manifest.
    notices : list, optional
        Receives human-readable notices (for example, a manifest rebuilt under ``force``).
    **denoise_kwargs
        Keywords of :func:`warpframe.denoise` (fields of :class:`warpframe.Options`, or
        ``options``).

    Returns
    -------
    list of dict
        One record per input: ``status`` ("ok" or "failed"), ``skipped`` (True when the output
        was up to date and not recomputed), times, statistics, ``params``, errors and
        ``warnings`` (the first line of each distinct warning its denoise raised).

    Raises
    ------
    ValueError, TypeError
        Before any cluster starts: a bad solver or noise parameter, ``workers`` or
        ``retries``; an input inside ``out_dir`` or an output that would overwrite an input;
        :class:`ManifestError`, :class:`FolderLockedError`, or (without ``force``) an existing
        file that is not this batch's output (:class:`BatchError`).
    """
    from .options import check_count

    # ---- everything checked before the folder is touched or a cluster starts
    noise = noise or None
    params = resolve_params(denoise_kwargs, noise)
    workers = check_count(workers, "workers")
    retries = check_count(retries, "retries", minimum=0)
    paths = [Path(p) for p in paths]
    out = Path(out_dir)
    root = Path(input_root) if input_root else (Path(os.path.commonpath([str(p.parent) for p in paths])) if paths else out)
    rout = out.resolve()
    jobs = []
    for src in paths:
        key = str(src.relative_to(root))
        jobs.append((key, src, out / key))
    if not _inside(root.resolve(), rout):
        for _, src, _ in jobs:
            if _inside(src.resolve(), rout):
                raise BatchError(f"{src}: the input lies inside the output folder {out} "
                                 "(leave it out: find_meshes(..., exclude=out_dir))")
    inputs = {src.resolve() for _, src, _ in jobs}
    for _, src, dst in jobs:
        if dst.resolve() in inputs:
            raise BatchError(f"{dst}: the output of {src} would overwrite an input")

    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):
        try:
            known = load_manifest(out)
        except ManifestError as exc:
            if not force:
                raise
            if notices is not None:
                notices.append(f"{exc.path} is not a warpframe manifest ({exc.why}); rebuilding it (--force)")
            known = {}
        todo, results, conflicts = [], {}, []
        for key, src, dst in jobs:
            rec = known.get(key)
            own = _is_own(rec, dst)
            if own and _is_current(rec, src, params):
                results[key] = dict(rec, status="ok", skipped=True)
                continue
            todo.append((key, src, dst))
            if not own and (dst.exists() or dst.is_symlink()):
                conflicts.append(dst)  # not this batch's recorded output: refused unless force
        if conflicts and not force:
            more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
            raise BatchError(f"{conflicts[0]}: already exists and is not an output recorded in {out / MANIFEST}"
                             f"{more}; use --force to overwrite")
        return _run(jobs, todo, results, known, out, client, workers, retries, noise, progress, params,
                    denoise_kwargs)


def _run(jobs, todo, results, known, out, client, workers, retries, noise, progress, params, denoise_kwargs):
    own_cluster = own_client = None
    if todo and client is None:
        from distributed import Client

        own_cluster = local_cluster(workers)
        client = own_client = Client(own_cluster)
    elif todo and isinstance(client, str):
        from distributed import Client

        client = own_client = Client(client)
    try:
        if todo:
            from distributed import as_completed

            # recorded before any output is written: a rerun after an interruption recomputes these
            # and overwrites what they left, which is this batch's, without --force
            for key, src, dst in todo:
                results[key] = {"key": key, "input": str(src), "output": str(dst), "status": PENDING, "params": params}
            write_manifest(out, {**known, **results})

            futs = {client.submit(process_one, str(src), str(dst), denoise_kwargs, noise, key=f"warpframe-{key}-{time.time_ns()}",
                                  retries=retries, pure=False): (key, src, dst) for key, src, dst in todo}
            bar = None
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(futs), desc="meshes", unit="mesh")
            for fut in as_completed(futs):
                key, src, dst = futs[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker died more often than retries
                    rec = {"input": str(src), "output": str(dst), "status": "failed",
                           "error": f"{type(exc).__name__}: {exc}"}
                rec["key"] = key
                rec["params"] = params
                rec["skipped"] = False
                results[key] = rec
                write_manifest(out, {**known, **results})
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
        write_manifest(out, {**known, **results})
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    return [results[key] for key, _, _ in jobs]
