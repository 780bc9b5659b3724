"""Mesh files: careful loading through trimesh, and our own atomic writers that keep what the
input held (its precision, its PLY properties and comments, its colour channels) and never
clobber an input."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import secrets
import signal
import threading
from pathlib import Path

import numpy as np

from .topology import validate_faces, validate_vertices

FORMATS = ("ply", "obj", "off", "stl", "glb")

#: Key of ``mesh.metadata`` under which :func:`load_mesh` records what the writers and
#: :func:`~warpframe.denoise_mesh` need: ``format``, ``dtype`` (the file's coordinate precision),
#: ``weld`` (``None``, or the inverse map of vertices that share a position) and, for PLY,
#: ``comments`` and ``obj_info``. The leading underscore keeps it out of glTF extras.
META = "_warpframe"

#: Formats whose writers cannot hold vertex or face colours.
_NO_COLOURS = ("stl", "off")


class MeshFileError(ValueError):
    """A mesh file that cannot be used: missing, unreadable, corrupt, or not a triangle mesh."""


# --------------------------------------------------------------------------- loading


def _count_obj_faces(data: bytes) -> int:
    return data.count(b"\nf ") + data.count(b"\nf\t") + int(data.startswith((b"f ", b"f\t")))


def _glb_parts(path: Path) -> int:
    """How many mesh primitives a GLB file's scene nodes place (the loader merges them), from its
    JSON chunk; 1 where it cannot be read."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(20)
            if len(head) < 20 or head[:4] != b"glTF" or head[16:20] != b"JSON":
                return 1
            doc = json.loads(fh.read(int.from_bytes(head[12:16], "little")))
        meshes = doc.get("meshes", [])
        return sum(len(meshes[node["mesh"]].get("primitives", [])) for node in doc.get("nodes", []) if "mesh" in node)
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError):
        return 1


def _off_keyword(path: Path) -> str:
    """The keyword that starts an OFF file, upper case (``OFF``, ``COFF``, ``NOFF``, ...; "" if none)."""
    try:
        with open(path, "rb") as fh:
            words = fh.read(64).split(None, 1)
    except OSError:
        return ""
    word = words[0].decode("ascii", "replace").upper() if words else ""
    return word if word.endswith("OFF") else ""


def _declared_faces(path: Path, ext: str, data: bytes | None = None) -> int | None:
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
            return _count_obj_faces(data if data is not None else path.read_bytes())
    except (OSError, ValueError):
        return None
    return None


def _line_keywords(pad: np.ndarray, starts: np.ndarray):
    """Codes of the keyword that starts each line (after up to 16 blanks): 1 v, 2 vt, 3 vn, 4 f, 0 other."""
    kp = starts.copy()
    for _ in range(16):
        blank = (pad[kp] == ord(" ")) | (pad[kp] == ord("\t"))
        if not blank.any():
            break
        kp += blank
    c0, c1, c2 = pad[kp], pad[kp + 1], pad[kp + 2]
    blank1 = (c1 == ord(" ")) | (c1 == ord("\t"))
    blank2 = (c2 == ord(" ")) | (c2 == ord("\t"))
    code = np.zeros(starts.size, dtype=np.int8)
    code[(c0 == ord("v")) & blank1] = 1
    code[(c0 == ord("v")) & (c1 == ord("t")) & blank2] = 2
    code[(c0 == ord("v")) & (c1 == ord("n")) & blank2] = 3
    code[(c0 == ord("f")) & blank1] = 4
    return code


_UTF8_BOM = b"\xef\xbb\xbf"


def _without_bom(data: bytes) -> bytes:
    """``data`` without a leading UTF-8 byte-order mark (some editors write one; read as text it
    would hide the first line's keyword, and every index after it would shift)."""
    return data[len(_UTF8_BOM):] if data.startswith(_UTF8_BOM) else data


def _read_obj(p: Path, data: bytes, notices: list | None):
    """The OBJ mesh of ``data`` (the file ``p``'s bytes, lines continued with ``\\`` joined):
    without texture coordinates, the geometry alone (:func:`_obj_geometry`), every ``v`` line a
    vertex in file order, referenced by a face or not (an isolated vertex, kept as it is); with
    them, one vertex per distinct ``v/vt`` pair (trimesh's split, which keeps the UV seams) and
    the unreferenced ``v`` lines are not kept (a notice says how many)."""
    import trimesh

    data = data.replace(b"\\\r\n", b" ").replace(b"\\\n", b" ")
    textured = re.search(rb"(?m)^[ \t]*vt[ \t]", data) is not None
    fixed = _obj_absolute_indices(data, p)
    if not textured:
        fixed = _obj_geometry(fixed)
    resolver = trimesh.resolvers.FilePathResolver(str(p))
    mesh = trimesh.load(io.BytesIO(fixed), file_type="obj", resolver=resolver, process=False, force="mesh",
                        maintain_order=not textured)
    if textured and notices is not None and isinstance(mesh, trimesh.Trimesh):
        lines = len(re.findall(rb"(?m)^[ \t]*v[ \t]", data))
        refs = b" ".join(re.findall(rb"(?m)^[ \t]*f[ \t]+([^#\r\n]*)", fixed)).split()
        used = len({r.split(b"/", 1)[0] for r in refs})  # the distinct v of the faces (absolute indices)
        if 0 < used < lines:
            notices.append(f"{p}: {lines - used} of its {lines} vertices are in no face; with texture coordinates "
                           "they are not kept (the output numbers the rest from 1)")
    return mesh


def _obj_lines(data: bytes):
    """(bytes, the bytes padded with 20 newlines, the newlines' positions, each line's first
    byte, each line's keyword code of :func:`_line_keywords`) of an OBJ file's ``data``."""
    buf = np.frombuffer(data, dtype=np.uint8)
    pad = np.concatenate([buf, np.full(20, ord("\n"), dtype=np.uint8)])
    nl = np.flatnonzero(buf == ord("\n"))
    starts = np.concatenate([[0], nl + 1])
    return buf, pad, nl, starts, _line_keywords(pad, starts)


def _obj_geometry(data: bytes) -> bytes:
    """The ``v`` and ``f`` lines of ``data`` alone, each face reference cut to its vertex
    (``f 1//4 2//4 3//4`` reads ``f 1 2 3``), vectorised over the bytes. trimesh would split
    the vertices by their normals, and give each ``o``, ``g`` or ``usemtl`` group a copy of
    every vertex in file order: the positions and the faces are what is denoised."""
    buf, _, nl, starts, code = _obj_lines(data)
    ends = np.append(nl + 1, buf.size)  # each line with its newline
    keep = np.repeat((code == 1) | (code == 4), ends - starts)
    slash = np.flatnonzero(buf == ord("/"))
    slash = slash[code[np.searchsorted(nl, slash)] == 4]
    if slash.size:  # a reference's /vt/vn part: from its first slash to the blank or line end after it
        seps = np.flatnonzero((buf == ord(" ")) | (buf == ord("\t")) | (buf == ord("\n")) | (buf == ord("\r")))
        at = np.searchsorted(seps, slash)
        end = np.where(at < seps.size, seps[np.minimum(at, seps.size - 1)], buf.size)
        first = np.r_[True, end[1:] != end[:-1]]  # a reference's first slash: the cuts do not overlap
        cut = np.zeros(buf.size + 1, dtype=np.int8)
        cut[slash[first]] = 1
        cut[end[first]] = -1
        keep &= np.cumsum(cut[:-1], dtype=np.int8) == 0
    return data if keep.all() else buf[keep].tobytes()


def _obj_absolute_indices(data: bytes, name) -> bytes:
    """Rewrite the relative (negative) indices of OBJ ``f`` lines as absolute ones.

    The OBJ spec: ``-1`` is the last ``v`` (``vt``, ``vn`` for the second and third field of a
    ``v/vt/vn`` reference) defined so far. Vectorised over the bytes of the file; returns
    ``data`` itself when there is no negative index (the usual case costs one pass over the
    minus signs).
    """
    if b"-" not in data:
        return data
    buf, pad, nl, starts, code = _obj_lines(data)
    n = buf.size
    minus = np.flatnonzero(buf == ord("-"))
    nxt = pad[minus + 1]
    prev = pad[minus - 1]  # minus - 1 == -1 reads the padding: a newline
    minus = minus[(nxt >= ord("0")) & (nxt <= ord("9")) & ((prev == ord(" ")) | (prev == ord("\t")) | (prev == ord("/")))]
    if minus.size == 0:
        return data
    line = np.searchsorted(nl, minus)  # the line of every candidate
    keep = code[line] == 4
    if not keep.any():
        return data  # minus signs of coordinates only
    minus, line = minus[keep], line[keep]
    hashes = np.flatnonzero(buf == ord("#"))  # not after a comment sign on the same line
    if hashes.size:
        h = np.searchsorted(hashes, minus) - 1
        keep = ~((h >= 0) & (hashes[np.maximum(h, 0)] >= starts[line]))
        minus, line = minus[keep], line[keep]
        if minus.size == 0:
            return data
    counts = np.stack([np.cumsum(code == 1), np.cumsum(code == 2), np.cumsum(code == 3)])  # defined up to each line
    # which field of the v/vt/vn reference: slashes since the last blank before the number
    blanks = np.flatnonzero((buf == ord(" ")) | (buf == ord("\t")))
    tok = blanks[np.searchsorted(blanks, minus) - 1]  # the blank after the keyword at the latest
    slashes = np.flatnonzero(buf == ord("/"))
    field = np.searchsorted(slashes, minus) - np.searchsorted(slashes, tok)
    if field.max() > 2:
        raise MeshFileError(f"{name}: a face refers to a vertex with more than three '/' fields")
    # the number after the minus
    value = np.zeros(minus.size, dtype=np.int64)
    length = np.zeros(minus.size, dtype=np.int64)
    active = np.ones(minus.size, dtype=bool)
    for j in range(18):
        d = pad[minus + 1 + j].astype(np.int64) - ord("0")
        active &= (d >= 0) & (d <= 9)
        if not active.any():
            break
        value = np.where(active, value * 10 + np.clip(d, 0, 9), value)
        length += active
    absolute = counts[field, line] + 1 - value
    if absolute.min() < 1:
        i = int(np.argmin(absolute))
        raise MeshFileError(f"{name}: line {int(line[i]) + 1}: relative index -{int(value[i])} refers to an element "
                            "before the first one")
    # splice: drop "-digits", insert the absolute number's digits at the same place
    span = 1 + length
    first = np.cumsum(span) - span
    drop = np.repeat(minus, span) + (np.arange(int(span.sum())) - np.repeat(first, span))
    kept = np.ones(n, dtype=bool)
    kept[drop] = False
    ndig = np.ones(minus.size, dtype=np.int64)
    for j in range(1, 19):
        ndig += absolute >= 10**j
    rep = np.repeat(np.arange(minus.size), ndig)
    pos = np.arange(rep.size) - np.repeat(np.cumsum(ndig) - ndig, ndig)  # digit position, most significant first
    power = 10 ** (ndig[rep] - 1 - pos)
    digits = ((absolute[rep] // power) % 10 + ord("0")).astype(np.uint8)
    out = np.insert(buf[kept], np.repeat(minus - first, ndig), digits)
    return out.tobytes()


def _ply_header(path: Path) -> dict:
    """``comments``, ``obj_info`` and the ``x`` property type of a PLY file's header."""
    comments: list[str] = []
    obj_info: list[str] = []
    xtype = None
    element = None
    with open(path, "rb") as fh:
        for _ in range(100000):
            raw = fh.readline()
            if not raw:
                break
            text = raw.decode("utf-8", errors="replace").rstrip("\r\n")
            words = text.split()
            if not words:
                continue
            if words[0] == "end_header":
                break
            if words[0] == "comment":
                comments.append(text.split("comment", 1)[1].strip())
            elif words[0] == "obj_info":
                obj_info.append(text.split("obj_info", 1)[1].strip())
            elif words[0] == "element" and len(words) > 1:
                element = words[1]
            elif words[0] == "property" and element == "vertex" and len(words) == 3 and words[2] == "x":
                xtype = words[1]
    return {"comments": comments, "obj_info": obj_info, "xtype": xtype}


_FLOAT32_TYPES = {"float", "float32", "half", "float16", "char", "int8", "uchar", "uint8", "short", "int16",
                  "ushort", "uint16"}


def _exact_rows(V: np.ndarray) -> np.ndarray:
    """Rows as three uint64 bit patterns; -0.0 is 0.0 (the same position)."""
    W = np.ascontiguousarray(V, dtype=np.float64) + 0.0
    return W.view(np.uint64).reshape(-1, 3)


def _mix(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser, elementwise on uint64 (wrapping arithmetic)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def weld_map(vertices) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices with bitwise identical positions: ``(first, inverse)`` or ``None`` when none repeat.

    ``first`` holds, in order of first occurrence, the index of each distinct position;
    ``vertices[first][inverse] == vertices``. Vectorised (a hash of the bit patterns, sorted and
    checked exactly).
    """
    V = np.asarray(vertices)
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 2:
        return None
    u = _exact_rows(V)
    h = _mix(_mix(_mix(u[:, 0]) ^ u[:, 1]) ^ u[:, 2])
    hs = np.sort(h)
    if not np.any(hs[1:] == hs[:-1]):
        return None  # no repeated hash: no repeated position
    order = np.argsort(h)
    sh = h[order]
    new = np.concatenate([[True], sh[1:] != sh[:-1]])
    su = u[order]
    same = np.all(su[1:] == su[:-1], axis=1)
    if not np.all(same | new[1:]):  # a hash collision (about n²/2⁶⁵): group the exact rows instead
        order = np.lexsort((u[:, 2], u[:, 1], u[:, 0]))
        su = u[order]
        new = np.concatenate([[True], np.any(su[1:] != su[:-1], axis=1)])
    group = np.cumsum(new) - 1
    idx = np.minimum.reduceat(order, np.flatnonzero(new))  # first occurrence of every distinct position
    if idx.size == V.shape[0]:
        return None
    inv = np.empty(len(u), dtype=np.int64)
    inv[order] = group
    by_first = np.argsort(idx)
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    return idx[by_first].astype(np.int64), rank[inv].astype(np.int64)


class WeldError(ValueError):
    """Welding a mesh (:func:`welded`) left no triangle."""


def welded(mesh, *, weld: bool | None = None):
    """The connectivity to solve on: ``(vertices, faces, inverse)``.

    With a weld (``weld=True``, or ``None`` and a map that :func:`load_mesh` recorded), vertices
    that share a position are one vertex: ``vertices`` holds the distinct ones, ``faces`` refer
    to them (triangles that collapse are dropped), and ``result[inverse]`` gives every vertex of
    ``mesh`` its welded vertex's value. Otherwise ``inverse`` is ``None`` and the mesh's own
    arrays come back. ValueError where the weld collapses every triangle.
    """
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces)
    inverse = None
    if weld is None:
        inverse = _record(mesh).get("weld")
        if inverse is not None and (len(inverse) != len(V) or (len(inverse) and int(np.max(inverse)) >= len(V))):
            inverse = None  # stale: the mesh changed since it was loaded
    elif weld:
        wm = weld_map(V)
        inverse = None if wm is None else wm[1]
    if inverse is None:
        return V, F, None
    inverse = np.asarray(inverse, dtype=np.int64)
    nu = int(inverse.max()) + 1
    first = np.full(nu, len(V), dtype=np.int64)
    np.minimum.at(first, inverse, np.arange(len(V), dtype=np.int64))
    if int(first.max()) >= len(V):  # not a map of this mesh (a welded vertex without copies)
        return V, F, None
    Fw = inverse[F]
    ok = (Fw[:, 0] != Fw[:, 1]) & (Fw[:, 1] != Fw[:, 2]) & (Fw[:, 0] != Fw[:, 2])
    if len(F) and not ok.any():
        raise WeldError(f"Every triangle of the mesh ({len(F)}) has at least two corners at one position: merging the "
                        "vertices that share a position (welding) leaves none.")
    return V[first], Fw[ok], inverse


def _read_ply(p: Path):
    """trimesh's PLY parser without the scene round trip of ``trimesh.load``, which wraps the
    mesh in a Scene and deep-copies it back out: a quarter of the time at 4M vertices
    (bench/results/io_large.md)."""
    import trimesh
    from trimesh.exchange.ply import load_ply

    with open(p, "rb") as fh:
        kwargs = load_ply(fh, resolver=trimesh.resolvers.FilePathResolver(str(p)))
    kwargs.pop("process", None)
    return trimesh.Trimesh(**kwargs, process=False)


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
        Loaded with ``process=False``: vertex order and faces are those of the file (OBJ: every
        ``v`` line, in a face or not; with texture coordinates, one vertex per distinct
        ``v/vt`` pair, as trimesh reads it, and a notice for the ``v`` lines in no face; a
        UTF-8 byte-order mark is skipped). ``mesh.metadata[META]``
        records the file's coordinate precision and, where vertices repeat a position (STL
        triangle soups, OBJ UV seams), the weld map that :func:`~warpframe.denoise_mesh`
        solves on.

    Raises
    ------
    MeshFileError
        Missing, unreadable or corrupt file, no triangles, or invalid geometry.
    """
    import trimesh

    p = _file_path(path, "input")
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
    data = None
    try:
        if ext == "obj":
            data = _without_bom(p.read_bytes())
            mesh = _read_obj(p, data, notices)
        elif ext == "ply":
            mesh = _read_ply(p)
        else:
            mesh = trimesh.load(p, process=False, force="mesh")
    except MeshFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types on corrupt input
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshFileError(f"{p}: not a readable {ext.upper()} mesh ({msg})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0:
        raise MeshFileError(f"{p}: contains no triangle mesh")
    declared = _declared_faces(p, ext, data)
    if len(mesh.faces) == 0:
        if declared:  # a truncated ASCII PLY parses to no faces
            raise MeshFileError(f"{p}: not a readable {ext.upper()} mesh (the header declares {declared} face{'s' if declared != 1 else ''}, "
                                "none could be read)")
        raise MeshFileError(f"{p}: the mesh has no faces")
    faces = np.asarray(mesh.faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshFileError(f"{p}: faces are not triangles")
    try:
        validate_vertices(np.asarray(mesh.vertices), name="vertices")
        validate_faces(faces, len(mesh.vertices))
    except (ValueError, TypeError) as exc:
        raise MeshFileError(f"{p}: {exc}") from None
    if declared is not None and declared < len(faces) and notices is not None:
        notices.append(f"{p}: {declared} polygon faces were triangulated into {len(faces)} triangles")
    parts = _glb_parts(p) if ext == "glb" else 1
    if parts > 1 and notices is not None:
        notices.append(f"{p}: its {parts} meshes (scene nodes) are merged into one; the output holds them as one mesh")
    keyword = _off_keyword(p) if ext == "off" else ""
    if keyword.startswith("C") and notices is not None and _vertex_colours(mesh, len(mesh.vertices)) is None:
        notices.append(f"{p}: the per-vertex colours of a {keyword} file are not read; they are not in the output")
    rec: dict = {"format": ext, "dtype": "float32" if ext in ("stl", "glb") else "float64"}
    if ext == "ply":
        try:
            head = _ply_header(p)
        except OSError:
            head = {"comments": [], "obj_info": [], "xtype": None}
        rec["dtype"] = "float32" if head.pop("xtype") in _FLOAT32_TYPES else "float64"
        rec.update(head)
    wm = weld_map(np.asarray(mesh.vertices))
    rec["weld"] = None if wm is None else wm[1]
    mesh.metadata[META] = rec
    return mesh


# --------------------------------------------------------------------------- output checks


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _file_path(path, what: str) -> Path:
    """``path`` as a Path; an empty name (which Path reads as ".") is a MeshFileError."""
    if isinstance(path, (str, bytes)) and not path:
        raise MeshFileError(f"the {what} file name is empty")
    return Path(path)


def check_output(path, *, inputs=(), force: bool = False, formats=None) -> Path:
    """Check an output path before any work is done.

    Refuses an input, a directory, an extension not in ``formats`` (when given), an existing
    file unless ``force``, and a folder that is missing or cannot be written to (tried with a
    temporary file, so that read-only mounts and ``/proc`` count too). Every message names
    ``path``.
    """
    out = _file_path(path, "output")
    for src in inputs:
        if _same_file(out, Path(src)) or out.resolve() == Path(src).resolve():
            raise MeshFileError(f"{out}: refusing to overwrite the input file")
    if out.is_dir():
        raise MeshFileError(f"{out}: is a directory (give a file name, for example {out / 'out.ply'})")
    if formats is not None:
        ext = out.suffix.lower().lstrip(".")
        if ext not in formats:
            got = f"'.{ext}'" if ext else "no extension"
            raise MeshFileError(f"{out}: unsupported output format {got} (expected one of {', '.join(formats)})")
    if out.exists() and not force:
        raise MeshFileError(f"{out}: already exists (use --force to overwrite)")
    parent = out.parent
    if not parent.exists():
        raise MeshFileError(f"{out}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise MeshFileError(f"{out}: {parent} is not a folder")
    try:
        with _temporary_file(out) as (fd, _):  # the probe never outlives the check, interrupted or not
            os.close(fd)
    except OSError as exc:
        raise MeshFileError(f"{out}: cannot write to the folder {parent} ({exc.strerror or exc})") from None
    return out


class Terminated(SystemExit):
    """SIGTERM arrived during :func:`atomic_write` (exit status 143, after the temp file is gone)."""


@contextlib.contextmanager
def _sigterm_raises():
    """In the main thread, while SIGTERM has its default action: make it raise :class:`Terminated`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    try:
        prev = signal.getsignal(signal.SIGTERM)
    except (ValueError, OSError):
        prev = None
    if prev is not signal.SIG_DFL:  # ignored, or somebody else's handler: leave it alone
        yield
        return

    def _raise(signum, frame):
        raise Terminated(128 + signum)

    signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, prev)


def _named(exc: OSError, path: Path, tmp: str) -> OSError:
    """The same error, naming the output instead of the temporary file."""
    if exc.filename in (None, tmp) and exc.errno is not None:
        return OSError(exc.errno, exc.strerror, str(path))
    return exc


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Write through a temporary file in the same folder, then ``os.replace`` it into place.

    A crash or interrupt at any point leaves either the old file or the new one, never a
    partial file; the temporary file is removed on failure, on Ctrl-C and (in the main thread,
    unless SIGTERM has a handler already) on SIGTERM, which then exits with status 143. Errors
    name ``path``, never the temporary file.
    """
    path = Path(path)
    with _sigterm_raises(), _temporary_file(path) as (fd, tmp):
        try:
            # created 0600 (as mkstemp would); give it the mode a plain open() would (or the old file's)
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
        except OSError as exc:
            raise _named(exc, path, tmp) from None


@contextlib.contextmanager
def _temporary_file(path: Path):
    """A new file beside ``path``, mode 0600, as (descriptor, name), removed when the block
    ends unless it was renamed away. Its name is chosen before the file is created, inside the
    block that removes it, so that an interrupt at any moment leaves nothing behind (mkstemp's
    name is only known once it returns). Errors name ``path``."""
    tmp = None
    try:
        while True:
            tmp = str(path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp")
            try:
                fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o600)
                break
            except FileExistsError:
                continue
            except OSError as exc:
                raise _named(exc, path, tmp) from None
        yield fd, tmp
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


# --------------------------------------------------------------------------- writers

_PLY_TYPES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double", "i8": "int64", "u8": "uint64", "f2": "float16"}
_COLOUR_CHANNEL = {"red": 0, "green": 1, "blue": 2, "alpha": 3, "r": 0, "g": 1, "b": 2, "a": 3,
                   "diffuse_red": 0, "diffuse_green": 1, "diffuse_blue": 2, "diffuse_alpha": 3}
_GEOMETRY = ("x", "y", "z", "nx", "ny", "nz")
_UV_NAMES = ("s", "t", "u", "v", "texture_u", "texture_v")
_INDEX_NAMES = ("vertex_indices", "vertex_index")
_CHUNK = 1 << 16


def _record(mesh) -> dict:
    md = getattr(mesh, "metadata", None)
    rec = md.get(META) if isinstance(md, dict) else None
    return rec if isinstance(rec, dict) else {}


def _precision(mesh, V: np.ndarray) -> np.dtype:
    """The file's precision (float64 when unknown), float64 where float32 would overflow."""
    want = np.dtype(_record(mesh).get("dtype", "float64"))
    if want == np.float32 and V.size and float(np.max(np.abs(V))) > float(np.finfo(np.float32).max):
        want = np.dtype(np.float64)
    return want


def _column(data, name: str, n: int):
    try:
        col = np.asarray(data[name])
    except (KeyError, ValueError, IndexError, TypeError):
        return None
    if col.dtype.names is not None or col.shape[:1] != (n,):
        return None
    col = col.reshape(n, -1)
    return col[:, 0] if col.shape[1] == 1 else None


def _ply_raw(mesh, element: str, n: int):
    """``(properties, data)`` of a PLY element that trimesh read, if it still has ``n`` rows."""
    md = getattr(mesh, "metadata", None)
    raw = md.get("_ply_raw") if isinstance(md, dict) else None
    try:
        el = raw[element]
        if int(el["length"]) != n or el.get("data") is None:
            return None
        return list(el["properties"].items()), el["data"]
    except (KeyError, TypeError, ValueError, AttributeError):
        return None


def _scalar_type(spec) -> np.dtype | None:
    if not isinstance(spec, str) or "$LIST" in spec:
        return None
    try:
        dt = np.dtype(spec)
    except TypeError:
        return None
    return dt.newbyteorder("<") if dt.kind in "iuf" else None


def _vertex_colours(mesh, n: int):
    vis = getattr(mesh, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "vertex":
        return None
    try:
        c = np.asarray(vis.vertex_colors)
    except Exception:  # noqa: BLE001
        return None
    return c if c.shape[:1] == (n,) and c.ndim == 2 else None


def _face_colours(mesh, m: int):
    vis = getattr(mesh, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "face":
        return None
    try:
        c = np.asarray(vis.face_colors)
    except Exception:  # noqa: BLE001
        return None
    return c if c.shape[:1] == (m,) and c.ndim == 2 else None


def _uv(mesh, n: int):
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv)
    return uv if uv.shape == (n, 2) and uv.dtype.kind == "f" else None


def _ply_extra_names(mesh) -> list[str]:
    """Per-vertex PLY properties beyond positions, normals, colours and texture coordinates."""
    got = _ply_raw(mesh, "vertex", len(mesh.vertices))
    if got is None:
        return []
    return [k for k, spec in got[0] if k not in _GEOMETRY and k not in _COLOUR_CHANNEL and k not in _UV_NAMES
            and _scalar_type(spec) is not None]


def _index_type(F: np.ndarray, spec) -> tuple[np.dtype, np.dtype]:
    count, index = np.dtype("u1"), np.dtype("<i4")
    if isinstance(spec, str) and "$LIST" in spec:
        m = re.match(r"\s*([<>=|]?\w+)\s*,\s*\(\$LIST,\)\s*([<>=|]?\w+)", spec)
        if m:
            with contextlib.suppress(TypeError):
                count = np.dtype(m.group(1)).newbyteorder("<")
                index = np.dtype(m.group(2)).newbyteorder("<")
    if index.kind not in "iu" or (F.size and int(F.max()) > np.iinfo(index).max):
        index = np.dtype("<i4") if not F.size or int(F.max()) <= np.iinfo(np.int32).max else np.dtype("<u4")
    if count.kind not in "iu":
        count = np.dtype("u1")
    return count, index


def _write_ply(mesh, fh) -> None:
    """Binary little-endian PLY through numpy structured arrays.

    From a PLY that trimesh read (``metadata['_ply_raw']`` with as many vertices): every scalar
    vertex property in its order and type (positions new; normals recomputed; colours from
    the mesh), the comments and obj_info lines, and the scalar face properties when the faces
    are the file's own. Otherwise: positions in the file's precision (float64 when unknown),
    colours as RGB (RGBA when some alpha is not 255), ``vertex_attributes`` and UVs.
    """
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces, dtype=np.int64)
    vfields = _ply_vertex_fields(mesh, V)
    ffields, index_name, index_spec = _ply_face_fields(mesh, len(F))
    count_t, index_t = _index_type(F, index_spec)
    fh.write(_ply_header_bytes(_record(mesh), len(V), len(F), vfields, ffields, index_name, count_t, index_t))
    _write_ply_blocks(fh, F, vfields, ffields, count_t, index_t)


def _ply_vertex_fields(mesh, V) -> list:
    """[(name, dtype, values)] of the vertex element: the source PLY's own properties when it has
    them (positions new, normals recomputed, colours from the mesh), else positions in the
    file's precision, colours, scalar ``vertex_attributes`` and UVs."""
    n = len(V)
    vcols = _vertex_colours(mesh, n)
    vfields: list = []  # (name, dtype, values)
    raw = _ply_raw(mesh, "vertex", n)
    if raw is not None:
        props, data = raw
        normals = None
        for name, spec in props:
            dt = _scalar_type(spec)
            if dt is None:
                continue  # list properties per vertex are not kept
            if name in ("x", "y", "z"):
                if dt.kind != "f" or dt.itemsize < 4:
                    dt = np.dtype("<f8")
                if dt == np.float32 and V.size and float(np.max(np.abs(V))) > float(np.finfo(np.float32).max):
                    dt = np.dtype("<f8")
                vfields.append((name, dt, V[:, "xyz".index(name)]))
            elif name in ("nx", "ny", "nz"):
                if normals is None:
                    normals = np.asarray(mesh.vertex_normals)
                vfields.append((name, dt, normals[:, ("nx", "ny", "nz").index(name)]))
            elif name in _COLOUR_CHANNEL and dt == np.uint8 and vcols is not None and \
                    _COLOUR_CHANNEL[name] < vcols.shape[1]:
                vfields.append((name, dt, vcols[:, _COLOUR_CHANNEL[name]]))
            else:
                col = _column(data, name, n)
                if col is not None:
                    vfields.append((name, dt, col))
        if not {"x", "y", "z"} <= {f[0] for f in vfields}:
            vfields = []
    if not vfields:
        dt = _precision(mesh, V).newbyteorder("<")
        vfields = [(c, dt, V[:, i]) for i, c in enumerate("xyz")]
        if vcols is not None:
            chans = 4 if vcols.shape[1] >= 4 and np.any(vcols[:, 3] != 255) else 3
            vfields += [(c, np.dtype("u1"), vcols[:, i]) for i, c in enumerate(("red", "green", "blue", "alpha")[:chans])]
        for name, val in getattr(mesh, "vertex_attributes", {}).items():
            val = np.asarray(val)
            if val.shape == (n,) and val.dtype.kind in "iuf" and name not in {f[0] for f in vfields} and \
                    re.fullmatch(r"\w+", str(name)):
                vfields.append((str(name), val.dtype.newbyteorder("<"), val))
        uv = _uv(mesh, n)
        if uv is not None and not {"s", "t"} & {f[0] for f in vfields}:
            vfields += [("s", uv.dtype.newbyteorder("<"), uv[:, 0]), ("t", uv.dtype.newbyteorder("<"), uv[:, 1])]
    return vfields


def _ply_face_fields(mesh, m: int) -> tuple[list, str, object]:
    """([(name, dtype, values)] of the face element's scalar properties, the name of its index
    list, the source's index list type or None)."""
    fraw = _ply_raw(mesh, "face", m)
    index_spec = None
    ffields: list = []
    fcols = _face_colours(mesh, m)
    if fraw is not None:
        props, data = fraw
        index_name = next((k for k, _ in props if k in _INDEX_NAMES), "vertex_indices")
        index_spec = dict(props).get(index_name)
        for name, spec in props:  # as many faces as the file's face element: its own (no polygons split)
            dt = _scalar_type(spec)
            if dt is None or name == index_name:
                continue
            if name in _COLOUR_CHANNEL and dt == np.uint8 and fcols is not None and _COLOUR_CHANNEL[name] < fcols.shape[1]:
                ffields.append((name, dt, fcols[:, _COLOUR_CHANNEL[name]]))
            else:
                col = _column(data, name, m)
                if col is not None:
                    ffields.append((name, dt, col))
    else:
        index_name = "vertex_indices"
        if fcols is not None:
            chans = 4 if fcols.shape[1] >= 4 and np.any(fcols[:, 3] != 255) else 3
            ffields = [(c, np.dtype("u1"), fcols[:, i]) for i, c in enumerate(("red", "green", "blue", "alpha")[:chans])]
    return ffields, index_name, index_spec


def _ply_header_bytes(rec: dict, n: int, m: int, vfields, ffields, index_name, count_t, index_t) -> bytes:
    """The header of the PLY that _write_ply_blocks fills."""
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}".rstrip() for c in rec.get("comments", [])]
    header += [f"obj_info {c}".rstrip() for c in rec.get("obj_info", [])]
    header.append(f"element vertex {n}")
    header += [f"property {_PLY_TYPES[dt.str[1:]]} {name}" for name, dt, _ in vfields]
    header.append(f"element face {m}")
    header.append(f"property list {_PLY_TYPES[count_t.str[1:]]} {_PLY_TYPES[index_t.str[1:]]} {index_name}")
    header += [f"property {_PLY_TYPES[dt.str[1:]]} {name}" for name, dt, _ in ffields]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("utf-8")


def _write_ply_blocks(fh, F, vfields, ffields, count_t, index_t) -> None:
    """The binary body, a million records at a time (no Python loop per element)."""
    n, m = (len(vfields[0][2]) if vfields else 0), len(F)
    vdt = np.dtype([(name, dt) for name, dt, _ in vfields])
    fdt = np.dtype([("__n", count_t), ("__idx", index_t, (3,))] + [(name, dt) for name, dt, _ in ffields])
    step = 1 << 20
    for s in range(0, n, step):
        block = np.empty(min(step, n - s), dtype=vdt)
        for name, _, val in vfields:
            block[name] = val[s : s + step]
        fh.write(block.tobytes())
    for s in range(0, m, step):
        block = np.empty(min(step, m - s), dtype=fdt)
        block["__n"] = 3
        block["__idx"] = F[s : s + step]
        for name, _, val in ffields:
            block[name] = val[s : s + step]
        fh.write(block.tobytes())


def _write_rows(fh, fmt: str, rows: np.ndarray) -> None:
    """``fmt % row`` for every row, in chunks: one C-level formatting call per chunk."""
    for s in range(0, len(rows), _CHUNK):
        block = rows[s : s + _CHUNK]
        fh.write(((fmt * len(block)) % tuple(block.ravel().tolist())).encode("ascii"))


def _float_format(mesh, V: np.ndarray) -> str:
    """``%r`` (shortest repr, round-trips float64) or ``%.9g`` (round-trips float32)."""
    return "%.9g" if _precision(mesh, V) == np.float32 else "%r"


def _write_obj(mesh, fh) -> None:
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    n = len(V)
    f = _float_format(mesh, V)
    fh.write(b"# warpframe\n")
    vis = getattr(mesh, "visual", None)
    colours = None
    if getattr(vis, "kind", None) in ("vertex", "face"):
        with contextlib.suppress(Exception):
            c = np.asarray(vis.vertex_colors)
            if c.shape[:1] == (n,) and c.ndim == 2 and c.shape[1] >= 3:
                colours = c[:, :3].astype(np.float64) / 255.0
    if colours is not None:
        _write_rows(fh, f"v {f} {f} {f} %.6g %.6g %.6g\n", np.hstack([V, colours]))
    else:
        _write_rows(fh, f"v {f} {f} {f}\n", V)
    uv = _uv(mesh, n)
    if uv is not None:
        _write_rows(fh, "vt %r %r\n", uv.astype(np.float64))
        _write_rows(fh, "f %d/%d %d/%d %d/%d\n", np.repeat(F + 1, 2, axis=1))
    else:
        _write_rows(fh, "f %d %d %d\n", F + 1)


def _write_off(mesh, fh) -> None:
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    f = _float_format(mesh, V)
    fh.write(f"OFF\n{len(V)} {len(F)} 0\n".encode("ascii"))
    _write_rows(fh, f"{f} {f} {f}\n", V)
    _write_rows(fh, "3 %d %d %d\n", F)


def dropped_on_save(mesh, path) -> list[str]:
    """What the output's format cannot hold of ``mesh``, as notices (empty when nothing is lost)."""
    out = Path(path)
    ext = out.suffix.lower().lstrip(".")
    lost = []
    if ext in _NO_COLOURS:
        kind = getattr(getattr(mesh, "visual", None), "kind", None)
        if kind in ("vertex", "face"):
            lost.append(f"{kind} colours")
        if _uv(mesh, len(mesh.vertices)) is not None:
            lost.append("texture coordinates")
    elif ext == "obj" and _has_alpha(mesh):
        lost.append("colour alpha")
    if ext != "ply":
        extra = _ply_extra_names(mesh)
        if extra:
            lost.append("PLY vertex propert" + ("ies " if len(extra) > 1 else "y ") + ", ".join(extra))
    notices = [f"{out}: .{ext} files cannot hold the input's {' and '.join(lost)}: not written"] if lost else []
    if ext in ("stl", "glb") and _record(mesh).get("dtype", "float64") == "float64":
        notices.append(f"{out}: .{ext} files hold float32 coordinates only: the float64 ones are rounded to float32 "
                       "(PLY, OBJ and OFF keep them)")
    return notices


def _has_alpha(mesh) -> bool:
    """Whether ``mesh`` has vertex or face colours with an alpha below 255 somewhere."""
    c = _vertex_colours(mesh, len(mesh.vertices))
    if c is None:
        c = _face_colours(mesh, len(mesh.faces))
    return c is not None and c.shape[1] == 4 and bool(np.any(c[:, 3] != 255))


def save_mesh(mesh, path, *, inputs=(), force: bool = False) -> Path:
    """Write ``mesh`` atomically; the format comes from the extension.

    PLY, OBJ and OFF keep the coordinates' precision (float64 unless the mesh was loaded from
    a float32 file): binary double properties, or the shortest decimal that reads back to the
    same double. PLY keeps, from a PLY input, its vertex properties, colour channels and
    comments. STL and GLB hold float32 only.
    """
    out = check_output(path, inputs=inputs, force=force, formats=FORMATS)
    ext = out.suffix.lower().lstrip(".")
    writer = {"ply": _write_ply, "obj": _write_obj, "off": _write_off}.get(ext)
    if writer is None:
        m = mesh.copy()
        m.metadata.pop(META, None)
        data = m.export(file_type=ext)
        if isinstance(data, str):
            data = data.encode()
    with atomic_write(out) as fh:
        if writer is not None:
            writer(mesh, fh)
        else:
            fh.write(data)
    return out


# --------------------------------------------------------------------------- strict JSON


def _json_safe(obj):
    """``obj`` with every non-finite float (inf, nan) as None and NumPy scalars and arrays as
    Python values, so that it serialises as strict JSON."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # NumPy scalar or array
        return _json_safe(obj.tolist())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def json_text(obj, **kwargs) -> str:
    """Strict JSON for every ``--json`` output, manifest and benchmark record: ``inf`` and ``nan`` become
    ``null`` (never the non-standard ``Infinity``/``NaN``), NumPy values become Python values."""
    kwargs.setdefault("indent", 2)
    return json.dumps(_json_safe(obj), allow_nan=False, **kwargs)
