"""Mesh files through trimesh: careful loading, and atomic writes that never clobber an input."""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from .topology import validate_faces, validate_vertices

FORMATS = ("ply", "obj", "off", "stl", "glb")


class MeshFileError(ValueError):
    """A mesh file that cannot be used: missing, unreadable, corrupt, or not a triangle mesh."""


def _declared_faces(path: Path, ext: str) -> int | None:
    """Face count that the file itself declares (to notice polygons that trimesh triangulated)."""
    try:
        if ext == "ply":
            with open(path, "rb") as fh:
                head = fh.read(65536)
            m = re.search(rb"element\s+face\s+(\d+)", head)
            return int(m.group(1)) if m else None
        if ext == "off":
            tokens: list[str] = []
            with open(path, encoding="utf-8", errors="replace") as fh:
                for line in fh:
                    tokens.extend(line.split("#", 1)[0].split())
                    if len(tokens) >= 4:
                        break
            if tokens and tokens[0].upper().endswith("OFF"):
                tokens = tokens[1:]
            return int(tokens[1]) if len(tokens) >= 2 else None
        if ext == "obj":
            with open(path, encoding="utf-8", errors="replace") as fh:
                return sum(1 for line in fh if line.startswith("f "))
    except (OSError, ValueError):
        return None
    return None


def load_mesh(path, *, notices: list | None = None):
    """Load a triangle mesh (PLY, OBJ, OFF, STL, GLB) and check it.

    Parameters
    ----------
    path : str or Path
    notices : list, optional
        Receives human-readable notices (for example, polygons that were triangulated).

    Returns
    -------
    trimesh.Trimesh
        Loaded with ``process=False``: vertex order and faces are those of the file.

    Raises
    ------
    MeshFileError
        Missing, unreadable or corrupt file, no triangles, or invalid geometry.
    """
    import trimesh

    p = Path(path)
    if not p.exists():
        raise MeshFileError(f"{p}: no such file")
    if p.is_dir():
        raise MeshFileError(f"{p}: is a directory, not a mesh file")
    ext = p.suffix.lower().lstrip(".")
    if ext not in FORMATS:
        raise MeshFileError(f"{p}: unsupported format '.{ext}' (expected one of {', '.join(FORMATS)})")
    if p.stat().st_size == 0:
        raise MeshFileError(f"{p}: empty file")
    try:
        with open(p, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise MeshFileError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        mesh = trimesh.load(p, process=False, force="mesh")
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types on corrupt input
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshFileError(f"{p}: not a readable {ext.upper()} mesh ({msg})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0:
        raise MeshFileError(f"{p}: contains no triangle mesh")
    if len(mesh.faces) == 0:
        raise MeshFileError(f"{p}: the mesh has no faces")
    faces = np.asarray(mesh.faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshFileError(f"{p}: faces are not triangles")
    try:
        validate_vertices(np.asarray(mesh.vertices), name="vertices")
        validate_faces(faces, len(mesh.vertices))
    except (ValueError, TypeError) as exc:
        raise MeshFileError(f"{p}: {exc}") from None
    declared = _declared_faces(p, ext)
    if declared is not None and declared < len(faces) and notices is not None:
        notices.append(f"{p}: {declared} polygon faces were triangulated into {len(faces)} triangles")
    return mesh


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path, *, inputs=(), force: bool = False) -> Path:
    """Refuse to write over an input, or over an existing file unless ``force``."""
    out = Path(path)
    for src in inputs:
        if _same_file(out, Path(src)) or out.resolve() == Path(src).resolve():
            raise MeshFileError(f"{out}: refusing to overwrite the input file")
    if out.exists() and not force:
        raise MeshFileError(f"{out}: already exists (use --force to overwrite)")
    if out.is_dir():
        raise MeshFileError(f"{out}: is a directory")
    if not out.parent.exists():
        raise MeshFileError(f"{out.parent}: no such directory")
    return out


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Write through a temporary file in the same folder, then ``os.replace`` it into place.

    A crash or interrupt at any point leaves either the old file or the new one, never a
    partial file; the temporary file is removed on failure.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would (or the old file's)
        if path.exists():
            perm = path.stat().st_mode & 0o7777
        else:
            umask = os.umask(0)
            os.umask(umask)
            perm = 0o666 & ~umask
        os.chmod(tmp, perm)
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def save_mesh(mesh, path, *, inputs=(), force: bool = False) -> Path:
    """Export ``mesh`` atomically; the format comes from the extension."""
    out = check_output(path, inputs=inputs, force=force)
    ext = out.suffix.lower().lstrip(".")
    if ext not in FORMATS:
        raise MeshFileError(f"{out}: unsupported output format '.{ext}' (expected one of {', '.join(FORMATS)})")
    data = mesh.export(file_type=ext)
    if isinstance(data, str):
        data = data.encode()
    with atomic_write(out) as fh:
        fh.write(data)
    return out
