"""Each package's public API: every name in ``__all__`` resolves, is documented, and importing stays cheap."""

import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["lipcap", "capture", "registration", "manifold", "synthesis", "viewer", "sample_rigs"]

#: the entry points each stage is known by (a subset of its ``__all__``)
ENTRY_POINTS = {
    "lipcap": {"LipcapError", "UsageError", "MeshSequence", "read_rig", "read_labels"},
    "capture": {"calibrate_folder", "reconstruct_take", "match_stereo"},
    "registration": {"register_take", "read_template"},
    "manifold": {"ManifoldModel"},
    "synthesis": {"load_space", "Synthesiser", "PhoneTargetModel"},
    "viewer": {"Scene", "open_sequences", "save"},
    "sample_rigs": {"generate", "render_take", "render_board_session"},
}


def _own_docstring(obj) -> str:
    doc = obj.__doc__ or ""
    if inspect.isclass(obj) and doc.startswith(f"{obj.__name__}("):  # a dataclass's generated signature
        return ""
    return doc.strip()


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_resolves_and_has_a_docstring(package):
    mod = importlib.import_module(package)
    assert mod.__all__ and len(set(mod.__all__)) == len(mod.__all__)
    assert ENTRY_POINTS[package] <= set(mod.__all__)
    for name in mod.__all__:
        obj = getattr(mod, name)
        if name == "__version__":
            assert isinstance(obj, str)
            continue
        assert callable(obj), f"{package}.{name}"
        assert _own_docstring(obj), f"{package}.{name} has no docstring"
        assert obj.__module__.split(".")[0] == package, f"{package}.{name} comes from {obj.__module__}"


@pytest.mark.parametrize("package", PACKAGES)
def test_an_unknown_name_is_an_attribute_error_naming_it(package):
    mod = importlib.import_module(package)
    with pytest.raises(AttributeError, match="no_such_name"):
        mod.no_such_name  # noqa: B018


def test_importing_every_package_loads_no_numerical_library():
    code = ("import sys; import " + ", ".join(PACKAGES) + "\n"
            "print(sorted(m for m in ('numpy', 'scipy', 'cv2', 'sklearn', 'open3d', 'pyvista', 'vtk') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
