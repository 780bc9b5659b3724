"""Batch denoising of whole collections as Dask tasks (``dask.distributed``).

Each mesh is one task: load, (optionally) add synthetic noise, denoise, write the output
atomically under the same relative path. A manifest (``OUTPUT_DIR/manifest.json``, rewritten
atomically after every finished mesh) records status, time, statistics and errors, so a batch
can be resumed: a rerun skips every mesh whose output exists and whose input still has the
hash recorded. One bad mesh is recorded as failed and does not stop the batch; a task whose
worker dies is retried by Dask (``retries``).
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

MANIFEST = "manifest.json"


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def find_meshes(input_dir, pattern: str = "*.ply") -> list[Path]:
    root = Path(input_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    return sorted(p for p in root.rglob(pattern) if p.is_file())


def process_one(src: str, dst: str, denoise_kwargs: dict, noise: dict | None = None) -> dict:
    """Denoise one mesh file into ``dst``; never raises: failures come back as records."""
    from .api import denoise_mesh
    from .io import load_mesh, save_mesh

    t0 = time.perf_counter()
    rec = {"input": src, "output": dst, "input_sha256": None}
    try:
        rec["input_sha256"] = file_sha256(src)
        mesh = load_mesh(src)
        truth = None
        if noise:
            from .noise import add_mixed_noise

            truth = mesh.vertices.copy()
            noisy, _ = add_mixed_noise(mesh.vertices, mesh.faces, **noise)
            mesh = mesh.copy()
            mesh.vertices = noisy
        out, res = denoise_mesh(mesh, return_result=True, **denoise_kwargs)
        Path(dst).parent.mkdir(parents=True, exist_ok=True)
        save_mesh(out, dst, inputs=[src], force=True)
        rec.update(status="ok", stats=res.stats(), vertices=len(mesh.vertices))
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


def load_manifest(out_dir) -> dict:
    p = Path(out_dir) / MANIFEST
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    return {r["key"]: r for r in data.get("meshes", []) if "key" in r}


def write_manifest(out_dir, records: dict) -> None:
    from .io import atomic_write

    data = {"meshes": sorted(records.values(), key=lambda r: r["key"])}
    with atomic_write(Path(out_dir) / MANIFEST, "w") as fh:
        json.dump(data, fh, indent=2, default=float)


def _is_current(rec: dict | None, src: Path, dst: Path) -> bool:
    return bool(rec) and rec.get("status") == "ok" and dst.exists() and rec.get("input_sha256") == file_sha256(src)


def denoise_many(paths, out_dir, client=None, *, input_root=None, workers: int = 2, retries: int = 2,
                 noise: dict | None = None, progress: bool = False, **denoise_kwargs) -> list[dict]:
    """Denoise many mesh files as Dask tasks and return the manifest records.

    Parameters
    ----------
    paths : list of path
        Mesh files.
    out_dir : path
        Outputs keep their path relative to ``input_root`` (default: the paths' common folder).
    client : distributed.Client, optional
        An existing client (for example connected to a cluster); otherwise a ``LocalCluster``
        with ``workers`` single-threaded worker processes is started and closed.
    retries : int
        How often Dask retries a task whose worker died.
    noise : dict, optional
        Keywords of :func:`warpframe.add_mixed_noise`: add synthetic noise first and record SNR
        and θ against the file's own vertices.
    **denoise_kwargs
        Keywords of :func:`warpframe.denoise`.

    Returns
    -------
    list of dict
        One record per input: ``status`` ("ok" or "failed"), ``skipped`` (True when the output
        was up to date and not recomputed), times, statistics and errors.
    """
    import os

    paths = [Path(p) for p in paths]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(input_root) if input_root else (Path(os.path.commonpath([str(p.parent) for p in paths])) if paths else out)
    known = load_manifest(out)
    todo, results = [], {}
    for src in paths:
        key = str(src.relative_to(root))
        dst = out / key
        if _is_current(known.get(key), src, dst):
            results[key] = dict(known[key], status="ok", skipped=True)
        else:
            todo.append((key, src, dst))
    own = None
    if todo and client is None:
        from distributed import Client, LocalCluster

        own = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(own)
    try:
        if todo:
            from distributed import as_completed

            futs = {client.submit(process_one, str(src), str(dst), denoise_kwargs, noise, key=f"warpframe-{key}-{time.time_ns()}",
                                  retries=retries, pure=False): key for key, src, dst in todo}
            bar = None
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(futs), desc="meshes", unit="mesh")
            for fut in as_completed(futs):
                key = futs[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker died more often than retries
                    rec = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
                rec["key"] = key
                rec["skipped"] = False
                results[key] = rec
                write_manifest(out, {**known, **results})
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
        write_manifest(out, {**known, **results})
    finally:
        if own is not None:
            client.close()
            own.close()
    return [results[str(Path(p).relative_to(root))] for p in paths]
