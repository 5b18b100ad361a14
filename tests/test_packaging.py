"""Packaging: every package folder is installed, and configs/assets are found from a built wheel."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_listed():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "dmap").rglob("__init__.py")}
    assert found <= listed, f"add to pyproject packages: {sorted(found - listed)}"
    gone = {p for p in listed if p.startswith("dmap.") and p not in found}
    assert not gone, f"remove from pyproject packages: {sorted(gone)}"
    assert cfg["package-dir"] == {"dmap": "dmap", "dmap_plugins": "plugins", "dmap_conf": "conf"}


def test_no_empty_packages():
    # a package folder holds code: a module besides its __init__.py, or an __init__.py with content
    for init in (REPO / "dmap").rglob("__init__.py"):
        folder = init.parent
        modules = [p for p in folder.iterdir() if p.suffix == ".py" and p.name != "__init__.py"]
        subpackages = [p for p in folder.iterdir() if (p / "__init__.py").is_file()]
        assert modules or subpackages or init.read_text().strip(), f"{folder.relative_to(REPO)} is an empty package"


def test_torch_requirement_admits_the_cpu_build():
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    torch = next(d for d in deps if re.match(r"torch\b", d))
    from packaging.specifiers import SpecifierSet

    spec = SpecifierSet(torch[len("torch"):])
    assert "2.13.0" in spec and "2.6.0" in spec  # the CPU build here, and older user builds


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    import shutil

    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("dmap", "plugins", "conf"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                          "-w", str(out), str(src)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return next(out.glob("dmap-*.whl"))


def test_wheel_contains_configs_plugins_and_example(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in ("dmap_conf/reconstruct.yaml", "dmap_conf/synth.yaml", "dmap_conf/experiment/no_refine.yaml",
                     "dmap_conf/paths/default.yaml", "dmap_plugins/oracle.py",
                     "dmap_plugins/assets/examples/synthetic_skirt.npz", "dmap/registry.py"):
        assert required in names, required
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[dmap]" in text and "dmap_plugins.oracle" in text


def test_configs_compose_from_the_installed_wheel(wheel, tmp_path):
    site = tmp_path / "site"
    run = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    # -I ignores PYTHONPATH and the checkout; the wheel's folder goes first on sys.path by hand
    code = (f"import sys; sys.path.insert(0, {str(site)!r}); import dmap, dmap_conf;"
            f"assert dmap.__file__.startswith({str(site)!r}), dmap.__file__;"
            "from dmap.cli.config import compose; cfg = compose('reconstruct', ['experiment=no_refine']);"
            "from dmap.registry import resolve_asset; example = resolve_asset(cfg.input);"
            f"import os; assert os.path.isfile(example) and example.startswith({str(site)!r}), example;"
            "print(cfg.garment_refiner.name)")
    env = {"DMAP_DISABLE_PLUGIN_AUTOLOAD": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "none"
