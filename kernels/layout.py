"""The constants that the host and both kernel sources must agree on, defined once.

- :data:`PARAMS`: the order of the solver's device parameter vector. The host writes it
  (``warpframe.backends.core``); the Warp kernels read it through ``wp.constant`` indices and the
  OpenCL kernels through ``-DP_<NAME>=<index>`` build options made by :func:`cl_defines`.
- :data:`GROUP_CODES`: the integer code of each grouping of the regulariser's coefficients.

The regulariser's operator is ``D W_high`` with ``D = diag(1, 1, 1, wodd, wodd, wodd)`` over the
high-pass rows 1-6 of the filter bank (0-based, as everywhere in the code): ``wodd`` weights
the odd rows 4-6.
"""

#: Device parameter vector, in order: the ALM penalty σ, the APG step τ, the regulariser
#: weight ν, the quadratic fidelity weight λ, the ℓ1 fidelity weight w1 and the odd-row weight.
PARAMS = ("sigma", "tau", "nu", "lam", "w1", "wodd")
PARAM_INDEX = {name: i for i, name in enumerate(PARAMS)}

#: Per-iteration step sizes of the primal-dual solver, in order (one row per iteration): the dual
#: step σ_k, the primal step τ_k and the extrapolation θ_k. The host precomputes the rows; the
#: Warp kernels read them through ``wp.constant`` indices, the OpenCL kernels through ``-DS_<NAME>``.
STEPS = ("sigma", "tau", "theta")
STEP_INDEX = {name: i for i, name in enumerate(STEPS)}

#: "none": elementwise |·|; "coordinate": the 6 high-pass coefficients of one vertex and one
#: coordinate; "vertex": all 6·d coefficients of one vertex.
GROUP_CODES = {"none": 0, "coordinate": 1, "vertex": 2}

#: The neighbour-table layouts the kernels read (docs/design.md §6): "csr", the rows one after
#: another behind ``offsets``; "hyb", a padded table of ``ELL_K`` slots per vertex, column-major
#: within slices of ``ELL_SLICE`` vertices, with a spill for the vertices of higher valence.
LAYOUTS = ("csr", "hyb")
ELL_K = 6
ELL_SLICE = 32

#: A vertex normal is undefined (zero) where the sum of its faces' area vectors is at most this
#: fraction of the sum of their lengths: faces that cancel (a face and its reversed copy, a
#: double-sided export) leave a sum of rounding, whose direction is noise. The host's
#: ``metrics.vertex_normals`` and both kernel sources' ``vertex_normals`` read it.
NORMAL_CANCEL = 1e-5


def cl_defines(layout: str = "csr") -> list[str]:
    """OpenCL build options that define ``P_SIGMA`` ..., ``S_SIGMA`` ..., ``GROUP_NONE`` ..., the
    neighbour-table layout (``LAYOUT_HYB``, ``ELL_K``, ``ELL_SLICE``) and ``NORMAL_CANCEL`` for
    ``frame.cl``."""
    if layout not in LAYOUTS:
        raise ValueError(f"Unknown neighbour-table layout {layout!r}; expected one of {LAYOUTS}.")
    opts = [f"-DLAYOUT_HYB={int(layout == 'hyb')}", f"-DELL_K={ELL_K}", f"-DELL_SLICE={ELL_SLICE}"]
    opts += [f"-DP_{name.upper()}={i}" for name, i in PARAM_INDEX.items()]
    opts += [f"-DS_{name.upper()}={i}" for name, i in STEP_INDEX.items()] + [f"-DN_STEPS={len(STEPS)}"]
    opts += [f"-DGROUP_{name.upper()}={code}" for name, code in GROUP_CODES.items()]
    return opts + [f"-DNORMAL_CANCEL={NORMAL_CANCEL!r}"]
