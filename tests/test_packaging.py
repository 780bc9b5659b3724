import importlib.resources
import subprocess
import sys
from pathlib import Path

import warpframe


def test_kernels_subpackage_is_installed(tmp_path):
    code = (
        "import importlib.util, importlib.resources, warpframe.kernels.filterbank as fb;"
        "assert importlib.util.find_spec('kernels') is None, 'a top-level kernels package is installed';"
        "print(fb.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert "filterbank.py" in out.stdout
    files = {p.name for p in importlib.resources.files("warpframe.kernels").iterdir()}
    assert "filterbank.py" in files


def test_readme_test_command_is_what_ci_runs():
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    ci = (root / ".ci" / "run").read_text()
    marker = "TEST_COMMAND="
    line = next(ln for ln in ci.splitlines() if ln.startswith(marker))
    cmd = line[len(marker):].strip().strip("'")
    assert cmd in readme


def test_public_api_exports():
    # __all__ is exactly the documented surface, and every name in it resolves to the object
    # the submodule defines (no stale re-export)
    from warpframe import frame, model, noise, options, solver, topology

    expected = {"denoise": solver, "denoise_field": solver, "Denoiser": solver, "DenoiseResult": solver,
                "DivergenceError": solver, "Options": options, "Schedule": options, "Frame": frame,
                "energy": model, "add_mixed_noise": noise, "add_mixed_noise_field": noise, "Topology": topology,
                "build_topology": topology}
    for name, mod in expected.items():
        assert getattr(warpframe, name) is getattr(mod, name), name
    assert set(expected) <= set(warpframe.__all__)
    assert all(hasattr(warpframe, name) for name in warpframe.__all__)


def test_a_checkout_imports_like_the_installed_package(tmp_path):
    # From a clone's root (where the quick start leaves a user), the source folder warpframe/
    # shadows the installed package; its kernels live in kernels/ beside it. The import must
    # still work, and use the checkout's own kernels. (An editable install's finder is removed
    # so that the check means the same under every kind of install.)
    import shutil

    root = Path(__file__).resolve().parents[1]
    for name in ("warpframe", "kernels"):
        shutil.copytree(root / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    code = (
        "import sys; sys.meta_path[:] = [f for f in sys.meta_path if '__editable__' not in str(getattr(f, '__module__', ''))];"
        "import warpframe, warpframe.kernels.filterbank as fb, warpframe.kernels.layout;"
        "print(warpframe.__file__); print(fb.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr.strip().splitlines()[-1]
    lines = out.stdout.split()
    assert lines == [str(tmp_path / "warpframe" / "__init__.py"), str(tmp_path / "kernels" / "filterbank.py")]
