"""Batch runs on a Dask LocalCluster: bitwise equal to a serial run, failures recorded,
resumable, and complete after a worker is killed."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

import warpframe as wf
from warpframe.batch import denoise_many, find_meshes, process_one
from warpframe.meshes import box, cad_part, icosphere, omega1, torus

distributed = pytest.importorskip("distributed", reason="dask.distributed is part of the test extra")


@pytest.fixture
def collection(tmp_path):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    meshes = {"a.ply": icosphere(3), "b.ply": cad_part(8), "sub/c.ply": box(7), "sub/d.ply": torus(20, 12),
              "e.ply": omega1(2)}
    for i, (name, (V, F)) in enumerate(meshes.items()):
        noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.3, amplitude=1.0, seed=i)
        trimesh.Trimesh(noisy, F, process=False).export(src / name)
    (src / "sub" / "corrupt.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n")
    return src


def test_local_cluster_matches_serial_and_records_failure(collection, tmp_path):
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "warpframe.cli", "batch", str(collection), str(out), "--workers", "2", "--quiet"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 3, p.stderr  # some meshes failed
    man = {r["key"]: r for r in json.loads((out / "manifest.json").read_text())["meshes"]}
    assert len(man) == 6
    assert man[os.path.join("sub", "corrupt.ply")]["status"] == "failed"
    assert "not a readable" in man[os.path.join("sub", "corrupt.ply")]["error"]
    ok = [k for k, r in man.items() if r["status"] == "ok"]
    assert len(ok) == 5
    # the same meshes denoised serially, in this process, give the same bytes
    serial = tmp_path / "serial"
    for key in ok:
        rec = process_one(str(collection / key), str(serial / key), {})
        assert rec["status"] == "ok"
        assert (serial / key).read_bytes() == (out / key).read_bytes(), key


def test_rerun_recomputes_only_what_is_missing(collection, tmp_path):
    out = tmp_path / "out"
    paths = [p for p in find_meshes(collection) if "corrupt" not in p.name]
    first = denoise_many(paths, out, workers=1, input_root=collection)
    assert all(r["status"] == "ok" and not r["skipped"] for r in first)
    (out / "a.ply").unlink()
    second = denoise_many(paths, out, workers=1, input_root=collection)
    recomputed = {r["key"] for r in second if not r["skipped"]}
    assert recomputed == {"a.ply"}
    assert all(r["status"] == "ok" for r in second)
    # a changed input is recomputed too (its hash no longer matches)
    V, F = icosphere(2)
    trimesh.Trimesh(V * 1.1, F, process=False).export(collection / "e.ply")
    third = denoise_many(paths, out, workers=1, input_root=collection)
    assert {r["key"] for r in third if not r["skipped"]} == {"e.ply"}


def test_killed_worker_still_gives_complete_manifest(collection, tmp_path):
    from distributed import Client, LocalCluster

    out = tmp_path / "out"
    paths = [p for p in find_meshes(collection) if "corrupt" not in p.name]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        seen = {}

        def killer():  # kill a worker as soon as the first mesh is done, so the rest is in flight
            deadline = time.time() + 120
            while not (out / "manifest.json").exists() and time.time() < deadline:
                time.sleep(0.01)
            seen["done_at_kill"] = len(json.loads((out / "manifest.json").read_text())["meshes"])
            os.kill(pids[0], signal.SIGKILL)

        import threading

        th = threading.Thread(target=killer)
        th.start()
        recs = denoise_many(paths, out, client, input_root=collection, retries=3)
        th.join()
    assert seen["done_at_kill"] < len(paths)
    assert len(recs) == len(paths)
    assert all(r["status"] == "ok" for r in recs), [r.get("error") for r in recs]
    man = json.loads((out / "manifest.json").read_text())["meshes"]
    assert len(man) == len(paths) and all(r["status"] == "ok" for r in man)
    for p in paths:
        assert (out / p.relative_to(collection)).stat().st_size > 0


def test_batch_usage_errors(tmp_path):
    p = subprocess.run([sys.executable, "-m", "warpframe.cli", "batch", str(tmp_path / "nope"), str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2 and "not a directory" in p.stderr and "Traceback" not in p.stderr
    (tmp_path / "empty").mkdir()
    p = subprocess.run([sys.executable, "-m", "warpframe.cli", "batch", str(tmp_path / "empty"), str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2 and "no files match" in p.stderr
