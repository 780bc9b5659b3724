"""The two kernel sources stay in step: the same kernels with the same parameter lists, the same
helper names, and the layout constants read from kernels/layout.py rather than typed again."""

import ast
import inspect
import re
import textwrap
from importlib import resources

import pytest

from warpframe.kernels import layout

CL = resources.files("warpframe.kernels").joinpath("frame.cl").read_text()


def _warp_module():
    from warpframe.kernels import warp_kernels

    return warp_kernels


def _cl_signatures(kind: str) -> dict[str, list[str]]:
    """{name: [parameter names]} of the OpenCL kernels ("__kernel") or inline helpers ("static inline")."""
    head = r"__kernel\s+void" if kind == "kernel" else r"static\s+inline\s+[\w\s\*]+?"
    out = {}
    for m in re.finditer(head + r"\s+(\w+)\s*\(([^)]*)\)\s*\{", CL):
        params = [re.split(r"[\s\*]+", p.strip())[-1] for p in m.group(2).split(",") if p.strip()]
        out[m.group(1)] = params
    return out


def _cl_macro_helpers() -> set[str]:
    """Function-like macros with lower-case names: the helpers that must fold at compile time."""
    return {m.group(1) for m in re.finditer(r"^#define\s+([a-z]\w*)\(", CL, flags=re.M)}


def _warp_objects(kind):
    k = _warp_module()
    import warp as wp

    cls = wp.Kernel if kind == "kernel" else wp.Function
    return {name: obj for name, obj in vars(k).items() if isinstance(obj, cls) and obj.func.__module__ == k.__name__}


def test_same_kernels_with_the_same_parameters():
    cl = _cl_signatures("kernel")
    wk = {name: list(inspect.signature(obj.func).parameters) for name, obj in _warp_objects("kernel").items()}
    assert set(cl) == set(wk), f"only in frame.cl: {set(cl) - set(wk)}; only in warp_kernels.py: {set(wk) - set(cl)}"
    for name in wk:
        assert cl[name] == wk[name], f"{name}: frame.cl takes {cl[name]}, warp_kernels.py takes {wk[name]}"


def test_same_helper_names():
    cl = set(_cl_signatures("helper")) | _cl_macro_helpers()
    wk = set(_warp_objects("helper"))
    assert cl == wk, f"only in frame.cl: {cl - wk}; only in warp_kernels.py: {wk - cl}"


def test_every_kernel_parameter_is_read():
    # no argument that a kernel takes and never uses (the old MT of prox_cols and dual_step)
    for name, params in _cl_signatures("kernel").items():
        body = CL[CL.index(f"void {name}("):]
        body = body[body.index("{"): _matching_brace(body, body.index("{"))]
        for p in params:
            assert re.search(rf"\b{p}\b", body), f"frame.cl kernel {name} never reads {p}"
    for name, obj in _warp_objects("kernel").items():
        fn = ast.parse(textwrap.dedent(inspect.getsource(obj.func))).body[0]
        read = {n.id for stmt in fn.body for n in ast.walk(stmt) if isinstance(n, ast.Name)}
        for p in inspect.signature(obj.func).parameters:
            assert p in read, f"warp kernel {name} never reads {p}"


def _matching_brace(s: str, start: int) -> int:
    depth = 0
    for i in range(start, len(s)):
        depth += {"{": 1, "}": -1}.get(s[i], 0)
        if depth == 0:
            return i
    raise AssertionError("unbalanced braces in frame.cl")


@pytest.mark.parametrize("name", layout.PARAMS)
def test_parameters_are_addressed_by_name(name):
    # both sources index the parameter vector through the layout's constants, never by number
    assert f"P_{name.upper()}" in CL
    assert f"P_{name.upper()} = wp.constant(PARAM_INDEX[\"{name}\"])" in inspect.getsource(_warp_module())
    assert not re.search(r"params\[\d\]", CL)
    assert not re.search(r"params\[\d\]", inspect.getsource(_warp_module()))


def test_cl_defines_cover_the_layout():
    defines = dict(opt[2:].split("=") for opt in layout.cl_defines())
    assert {f"P_{p.upper()}": str(i) for i, p in enumerate(layout.PARAMS)}.items() <= defines.items()
    assert {f"GROUP_{g.upper()}": str(c) for g, c in layout.GROUP_CODES.items()}.items() <= defines.items()
    assert not re.search(r"#define\s+(P_|GROUP_|ELL_|LAYOUT_)", CL), "frame.cl must not define the layout constants"
    for name in layout.LAYOUTS:
        table = dict(opt[2:].split("=") for opt in layout.cl_defines(name))
        assert table["LAYOUT_HYB"] == str(int(name == "hyb"))
        assert (table["ELL_K"], table["ELL_SLICE"]) == (str(layout.ELL_K), str(layout.ELL_SLICE))
    with pytest.raises(ValueError, match="layout 'ell'"):
        layout.cl_defines("ell")
