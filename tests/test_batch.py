"""Batch runs on a Dask LocalCluster: bitwise equal to a serial run, failures recorded,
resumable, and complete after a worker is killed."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import trimesh

import warpframe as wf
from warpframe.batch import BatchError, denoise_many, find_meshes, process_one
from warpframe.io import load_mesh
from warpframe.meshes import box, cad_part, icosphere, omega1, torus

distributed = pytest.importorskip("distributed", reason="dask.distributed is part of the test extra")

#: LocalCluster keywords that bind no fixed port: the scheduler's HTTP server (health routes)
#: starts even without a dashboard and would try Dask's 8787 (warpframe.batch.local_cluster).
NO_FIXED_PORT = dict(threads_per_worker=1, processes=True, scheduler_port=0, dashboard_address=None,
                     worker_dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})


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


def test_rerun_recomputes_only_what_is_missing(collection, tmp_path, client):
    # one cluster for the three runs: what is tested is which meshes each run recomputes
    out = tmp_path / "out"
    paths = [p for p in find_meshes(collection) if "corrupt" not in p.name]
    first = denoise_many(paths, out, client, input_root=collection)
    assert all(r["status"] == "ok" and not r["skipped"] for r in first)
    (out / "a.ply").unlink()
    second = denoise_many(paths, out, client, input_root=collection)
    recomputed = {r["key"] for r in second if not r["skipped"]}
    assert recomputed == {"a.ply"}
    assert all(r["status"] == "ok" for r in second)
    # a changed input is recomputed too (its hash no longer matches)
    V, F = icosphere(2)
    trimesh.Trimesh(V * 1.1, F, process=False).export(collection / "e.ply")
    third = denoise_many(paths, out, client, input_root=collection)
    assert {r["key"] for r in third if not r["skipped"]} == {"e.ply"}


def test_killed_worker_still_gives_complete_manifest(collection, tmp_path):
    from distributed import Client, LocalCluster

    out = tmp_path / "out"
    paths = [p for p in find_meshes(collection) if "corrupt" not in p.name]
    with LocalCluster(n_workers=2, **NO_FIXED_PORT) as cluster, Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        seen = {}

        def done():  # the meshes the manifest records as finished (the others: pending)
            try:
                return sum(r["status"] == "ok" for r in json.loads((out / "manifest.json").read_text())["meshes"])
            except (OSError, ValueError):
                return 0

        def killer():  # kill a worker as soon as the first mesh is done, so the rest is in flight
            deadline = time.time() + 120
            while not done() and time.time() < deadline:
                time.sleep(0.01)
            seen["done_at_kill"] = done()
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


# --------------------------------------------------------------------------- refusals and parameters

CLI = [sys.executable, "-m", "warpframe.cli", "batch"]
# the environment's Warp prints this on stderr when it finds no GPU; it is not warpframe's output
ENV_NOISE = ("Warp CUDA warning",)


def _stderr_lines(p):
    return [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith(ENV_NOISE)]


def _one_error_line(p, *needles):
    lines = _stderr_lines(p)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert len(lines) == 1 and lines[0].startswith("warpframe: error: "), p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _cli(*args, timeout=120, cwd=None):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture
def tiny(tmp_path):
    """Two tiny meshes: in/a.ply and in/sub/b.ply."""
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    for name, (V, F) in {"a.ply": icosphere(1), "sub/b.ply": box(2)}.items():
        trimesh.Trimesh(V, F, process=False).export(src / name)
    return src


@pytest.fixture(scope="module")
def client():
    """One single-worker cluster shared by the tests that need a run but not a cluster start."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, **NO_FIXED_PORT) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture
def no_cluster(monkeypatch):
    """Any LocalCluster start fails the test (refusals must come before one; no hang on 0 workers)."""
    def refuse(*a, **k):
        raise AssertionError("a LocalCluster was started")

    import distributed.deploy as deploy

    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    monkeypatch.setattr(deploy, "LocalCluster", refuse)


def _manifest(out):
    return {r["key"]: r for r in json.loads((out / "manifest.json").read_text())["meshes"]}


# 4 ---------------------------------------------------------------------------

def test_existing_file_not_ours_is_refused_without_force(tiny, tmp_path, client):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.ply").write_bytes(b"somebody else's file")
    p = _cli(tiny, out, "--workers", "1", "--quiet")
    _one_error_line(p, str(out / "a.ply"), "--force", "manifest.json")
    assert (out / "a.ply").read_bytes() == b"somebody else's file"
    assert not (out / "manifest.json").exists() and not (out / "sub").exists()
    paths = find_meshes(tiny)
    with pytest.raises(ValueError, match="already exists and is not an output recorded"):
        denoise_many(paths, out, client, input_root=tiny)
    assert (out / "a.ply").read_bytes() == b"somebody else's file"
    recs = denoise_many(paths, out, client, input_root=tiny, force=True)
    assert all(r["status"] == "ok" and not r["skipped"] for r in recs)
    assert (out / "a.ply").read_bytes() != b"somebody else's file"
    # the batch's own outputs: a rerun without --force is fine (and skips them)
    assert all(r["skipped"] for r in denoise_many(paths, out, client, input_root=tiny))
    # an own output edited by hand is no longer the recorded one: refused again
    with open(out / "sub" / "b.ply", "ab") as fh:
        fh.write(b"\n")
    with pytest.raises(ValueError, match="b.ply: already exists"):
        denoise_many(paths, out, client, input_root=tiny)
    p = _cli(tiny, out, "--workers", "1", "--force", "--quiet")
    assert p.returncode == 0, p.stderr
    assert {k: r["skipped"] for k, r in _manifest(out).items()} == {"a.ply": True, os.path.join("sub", "b.ply"): False}


# 5 ---------------------------------------------------------------------------

def test_rerun_with_other_parameters_is_recomputed(tiny, tmp_path, client):
    out = tmp_path / "out"
    paths = find_meshes(tiny)
    first = denoise_many(paths, out, client, input_root=tiny)
    assert all(r["status"] == "ok" and not r["skipped"] for r in first)
    # λ, ν, polish and displacement come from each mesh's noise estimate: recorded as "auto"
    assert first[0]["params"]["solver"]["lam"] == "auto" and first[0]["params"]["noise"] is None
    # the default spelled out resolves to the same parameters: up to date
    assert all(r["skipped"] for r in denoise_many(paths, out, client, input_root=tiny, auto=True, strength=None))
    # (a scheduler's address works as the client too: connected to, then closed)
    other = denoise_many(paths, out, client.scheduler.address, input_root=tiny, lam=50.0)
    assert not any(r["skipped"] for r in other) and all(r["status"] == "ok" for r in other)
    assert all(r["params"]["solver"]["lam"] == 50.0 for r in _manifest(out).values())
    from warpframe.options import Options

    assert all(r["skipped"] for r in denoise_many(paths, out, client, input_root=tiny, options=Options(lam=50.0)))
    noise = {"impulse_ratio": 0.1, "sigma": 0.2, "amplitude": 1.0, "seed": 3}
    noisy = denoise_many(paths, out, client, input_root=tiny, lam=50.0, noise=noise)
    assert not any(r["skipped"] for r in noisy)
    assert noisy[0]["params"]["noise"] == {**noise, "mu": 0.0, "scale": "edge"}
    again = denoise_many(paths, out, client, input_root=tiny, lam=50.0, noise=dict(noise, seed=4))
    assert not any(r["skipped"] for r in again)
    assert all(r["skipped"] for r in denoise_many(paths, out, client, input_root=tiny, lam=50.0, noise=dict(noise, seed=4)))


# 6 ---------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -1])
def test_workers_must_be_positive(tiny, tmp_path, no_cluster, n):
    with pytest.raises(ValueError, match="'workers' must be a positive integer"):
        denoise_many(find_meshes(tiny), tmp_path / "out", workers=n, input_root=tiny)
    assert not (tmp_path / "out").exists()
    p = _cli(tiny, tmp_path / "out", "--workers", n, timeout=60)
    _one_error_line(p, "workers")
    assert not (tmp_path / "out").exists()


# 7 ---------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["[]", "null", '"a string"', "{}", '{"meshes": [1]}', "{not json", ""])
def test_malformed_manifest_is_refused(tiny, tmp_path, no_cluster, text):
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text(text)
    with pytest.raises(ValueError, match=r"manifest.json is not a warpframe manifest .*; move it away or pass --force"):
        denoise_many(find_meshes(tiny), out, input_root=tiny)
    assert (out / "manifest.json").read_text() == text
    assert sorted(x.name for x in out.iterdir()) == ["manifest.json"]  # no lock left behind


def test_malformed_manifest_cli_and_force_rebuilds(tiny, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text("[]")
    p = _cli(tiny, out, "--workers", "1", timeout=60)
    _one_error_line(p, str(out / "manifest.json"), "is not a warpframe manifest", "--force")
    assert "internal error" not in p.stderr and (out / "manifest.json").read_text() == "[]"
    p = _cli(tiny, out, "--workers", "1", "--force")
    assert p.returncode == 0, p.stderr
    notes = _stderr_lines(p)
    assert len(notes) == 1 and "is not a warpframe manifest" in notes[0] and "rebuilding" in notes[0], p.stderr
    assert len(_manifest(out)) == 2


# 8 ---------------------------------------------------------------------------

def test_folder_held_by_another_batch_is_refused(tiny, tmp_path, no_cluster):
    from warpframe import batch

    out = tmp_path / "out"
    out.mkdir()
    lock = out / ".warpframe-batch.lock"
    # a concurrent writer, simulated: it holds the lock (created with O_EXCL, as the batch does)
    fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    os.write(fd, json.dumps({"pid": os.getpid(), "host": __import__("socket").gethostname(), "started": "now"}).encode())
    os.close(fd)
    with pytest.raises(ValueError, match="another batch is writing into"):
        denoise_many(find_meshes(tiny), out, input_root=tiny)
    p = _cli(tiny, out, "--workers", "1", timeout=60)
    _one_error_line(p, str(lock), f"pid {os.getpid()}", "remove this lock file")
    assert lock.exists() and not (out / "manifest.json").exists()
    assert batch.LOCK == lock.name
    # a lock left by a process that is gone (killed): named as such, still not broken silently
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(json.dumps({"pid": dead.pid, "host": __import__("socket").gethostname(), "started": "then"}))
    with pytest.raises(ValueError, match=f"pid {dead.pid} .* which is no longer running.*remove this lock file"):
        denoise_many(find_meshes(tiny), out, input_root=tiny)
    lock.unlink()
    with pytest.raises(ValueError, match="not a warpframe manifest"):  # released after a refusal too
        (out / "manifest.json").write_text("null")
        denoise_many(find_meshes(tiny), out, input_root=tiny)
    assert not lock.exists()


def test_two_concurrent_batches_into_one_folder_lose_nothing(tmp_path):
    out = tmp_path / "out"
    ins = []
    for i, (V, F) in enumerate([icosphere(1), box(2)]):
        d = tmp_path / f"in{i}"
        d.mkdir()
        trimesh.Trimesh(V, F, process=False).export(d / f"m{i}.ply")
        ins.append(d)
    runs = [subprocess.Popen([*CLI, str(d), str(out), "--workers", "1", "--quiet"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for d in ins]
    results = []
    for r in runs:
        _, err = r.communicate(timeout=180)
        results.append((r.returncode, err))
    for d, (rc, err) in zip(ins, results):
        if rc == 2:  # the folder was held by the other run: refused in one line, nothing written
            assert "another batch is writing into" in err, err
            p = _cli(d, out, "--workers", "1", "--quiet")
            rc, err = p.returncode, p.stderr
        assert rc == 0, err
    man = _manifest(out)
    assert set(man) == {"m0.ply", "m1.ply"} and all(r["status"] == "ok" for r in man.values())
    assert not (out / ".warpframe-batch.lock").exists()


# 9 ---------------------------------------------------------------------------

def test_output_folder_inside_the_input_folder_is_not_an_input(tiny, client):
    out = tiny / "denoised"
    denoise_many([tiny / "a.ply", tiny / "sub" / "b.ply"], out, client, input_root=tiny)
    assert (out / "a.ply").exists() and (out / "manifest.json").exists()
    for _ in range(2):  # reruns find only the two inputs, both up to date
        p = _cli(tiny, out, "--workers", "1")
        assert p.returncode == 0, p.stderr
        assert "2 ok (2 up to date, skipped), 0 failed" in p.stdout, p.stdout
    assert set(_manifest(out)) == {"a.ply", os.path.join("sub", "b.ply")}
    assert not (out / "denoised").exists()
    # the search leaves the output folder out, manifest and lock included
    found = find_meshes(tiny, "*", exclude=out)
    assert sorted(p.relative_to(tiny).as_posix() for p in found) == ["a.ply", "sub/b.ply"]
    assert find_meshes(out, exclude=out) == find_meshes(out)  # a folder containing the search root excludes nothing
    # through the API, an input inside the output folder is refused rather than denoised again
    with pytest.raises(ValueError, match="inside the output folder"):
        denoise_many(find_meshes(tiny), out, client, input_root=tiny)


# 10 --------------------------------------------------------------------------

@pytest.mark.parametrize("args, name", [(["--lam", "-1"], "lam"), (["--tol", "nan"], "tol"),
                                        (["--odd-weight", "2"], "odd_weight"),
                                        (["--noise-impulse-ratio", "1.5"], "impulse_ratio"),
                                        (["--noise-impulse-ratio", "0.1", "--noise-sigma", "nan"], "sigma"),
                                        (["--noise-impulse-ratio", "0.1", "--noise-amplitude", "-1"], "amplitude")])
def test_bad_parameters_refused_before_a_cluster(tiny, tmp_path, args, name):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    p = _cli(tiny, out, "--workers", "1", *args, timeout=60)
    _one_error_line(p, f"'{name}'")
    assert not out.exists(), "nothing is written for a refused batch"
    assert time.perf_counter() - t0 < 30


NOISE = {"impulse_ratio": 0.1, "sigma": 0.1, "amplitude": 1.0}


@pytest.mark.parametrize("kw, exc, name", [({"lam": -1.0}, ValueError, "lam"), ({"polish": -2}, ValueError, "polish"),
                                           ({"bogus": 1}, TypeError, "bogus"),
                                           ({"noise": dict(NOISE, sigma=-1)}, ValueError, "sigma"),
                                           ({"noise": dict(NOISE, bogus=2)}, TypeError, "bogus"),
                                           ({"noise": dict(NOISE, seed=1.5)}, (TypeError, ValueError), "seed"),
                                           ({"retries": -1}, ValueError, "retries")])
def test_bad_parameters_api_refused_before_a_cluster(tiny, tmp_path, no_cluster, kw, exc, name):
    with pytest.raises(exc, match=name):
        denoise_many(find_meshes(tiny), tmp_path / "out", input_root=tiny, **kw)
    assert not (tmp_path / "out").exists()


# 26 --------------------------------------------------------------------------

@pytest.fixture
def port_8787_taken():
    """Hold 127.0.0.1:8787 (Dask's dashboard port) for the test, if nobody else does already."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("127.0.0.1", 8787))
        s.listen(1)
    except OSError:
        pass  # already held by another process: the case itself
    yield
    s.close()


def test_no_fixed_port_when_8787_is_taken(tiny, tmp_path, port_8787_taken):
    p = _cli(tiny, tmp_path / "out", "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert _stderr_lines(p) == [], p.stderr
    # in this process too (pytest turns warnings into errors): no "Port 8787 is already in use"
    recs = denoise_many(find_meshes(tiny), tmp_path / "out2", workers=1, input_root=tiny)
    assert all(r["status"] == "ok" for r in recs)


def test_manifest_is_strict_json(tmp_path):
    # non-finite statistics (an infinite SNR of a mesh against itself) are null, never Infinity
    import json

    from warpframe.batch import write_manifest

    write_manifest(tmp_path, {"m.ply": {"key": "m.ply", "status": "ok", "snr": float("inf"), "theta": float("nan")}})
    text = (tmp_path / "manifest.json").read_text()
    rec = json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))["meshes"][0]
    assert rec["snr"] is None and rec["theta"] is None


def test_a_mesh_kept_as_it_was_is_recorded_with_its_warning(tiny, tmp_path):
    """box(2), 26 vertices, is too small to read: it comes back as it was, and the record says
    so in ``warnings`` (a worker's stderr would lose it); the 42-vertex sphere has none."""
    kept = process_one(str(tiny / "sub" / "b.ply"), str(tmp_path / "b.ply"), {})
    assert kept["status"] == "ok" and kept["stats"]["kept_vertices"] == 26
    assert len(kept["warnings"]) == 1 and "too small to read" in kept["warnings"][0]
    assert np.array_equal(load_mesh(tmp_path / "b.ply").vertices, load_mesh(tiny / "sub" / "b.ply").vertices)
    solved = process_one(str(tiny / "a.ply"), str(tmp_path / "a.ply"), {})
    assert solved["status"] == "ok" and solved["warnings"] == []
    # the notices of the load and the save too: a quad triangulated, colours an STL cannot hold
    V, F = icosphere(2)
    quads = "".join("v %r %r %r\n" % tuple(x) for x in V.tolist()) + "f 1 2 3 4\n" + "".join(
        "f %d %d %d\n" % tuple(f) for f in (F + 1).tolist())
    (tmp_path / "q.obj").write_text(quads)
    rec = process_one(str(tmp_path / "q.obj"), str(tmp_path / "q.stl"), {"max_outer": 3})
    assert rec["status"] == "ok", rec.get("error")
    assert any("were triangulated" in w for w in rec["warnings"]), rec["warnings"]
    assert any("float32" in w for w in rec["warnings"]), rec["warnings"]
    p = subprocess.run([sys.executable, "-m", "warpframe.cli", "batch", str(tiny), str(tmp_path / "out"), "--workers", "1"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert f"warning: {os.path.join('sub', 'b.ply')}: every component of this mesh is too small" in p.stdout


def test_an_interrupted_batch_resumes_without_force(tiny, tmp_path, client):
    """Ctrl-C between a worker's write and the manifest's left an output that no record owned,
    and the rerun refused it without --force. The meshes are now recorded as pending before any
    task runs: the rerun redoes them and overwrites what they left."""
    out = tmp_path / "out"
    paths = find_meshes(tiny, "*.ply")

    class Interrupted:  # a client whose first submit is where Ctrl-C lands
        def submit(self, *a, **k):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        denoise_many(paths, out, Interrupted(), input_root=tiny)
    man = _manifest(out)
    assert sorted(man) == ["a.ply", os.path.join("sub", "b.ply")]
    assert {r["status"] for r in man.values()} == {"pending"}
    (out / "a.ply").write_bytes(b"half written by a worker that was stopped")  # what the interruption left
    recs = denoise_many(paths, out, client, input_root=tiny)
    assert [r["status"] for r in recs] == ["ok", "ok"] and not any(r["skipped"] for r in recs)
    assert len(load_mesh(out / "a.ply").vertices) == 42
    # a file that no record owns is still refused
    (out / "stray.ply").write_bytes(b"not ours")
    (tiny / "stray.ply").write_bytes((tiny / "a.ply").read_bytes())
    with pytest.raises(BatchError, match="not an output recorded"):
        denoise_many(find_meshes(tiny, "*.ply"), out, client, input_root=tiny)


@pytest.mark.parametrize("pattern", ["../*.ply", "sub/../../*.ply", "/tmp/*.ply"])
def test_a_pattern_that_leaves_the_input_folder_is_refused(tiny, tmp_path, pattern):
    with pytest.raises(ValueError, match="must stay inside"):
        find_meshes(tiny / "sub", pattern)
    p = subprocess.run([sys.executable, "-m", "warpframe.cli", "batch", str(tiny / "sub"), str(tmp_path / "out"),
                        "--pattern", pattern], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 2 and "must stay inside" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists()
