"""What `pip install` puts into site-packages: calt_env alone, baselines as calt_env.baselines."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_installed_packages_are_calt_env_and_its_subpackages_only():
    packages = _setuptools()["packages"]
    assert all(p == "calt_env" or p.startswith("calt_env.") for p in packages), packages
    on_disk = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "calt_env").rglob("__init__.py")
    }
    assert on_disk | {"calt_env.baselines"} == set(packages)  # no subpackage left out


def test_package_data_covers_every_data_file():
    """calt_env's files that are not Python source (calt_env.benchmarl's task configs) install
    through package-data: each matches one of its globs."""
    globs = _setuptools()["package-data"]["calt_env"]
    package = ROOT / "calt_env"
    data = [
        p.relative_to(package)
        for p in package.rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    ]
    assert data
    for path in data:
        assert any(path.match(glob) for glob in globs), path


def test_baselines_install_from_the_top_level_folder():
    assert _setuptools()["package-dir"] == {"calt_env.baselines": "baselines"}
    import calt_env.baselines

    assert Path(calt_env.baselines.__file__).parent == ROOT / "baselines"


def test_outside_the_checkout_only_calt_env_is_importable(tmp_path):
    """From another folder, none of the repository's top-level tools is importable (another
    distribution may own the name: torchrl 0.14 installs a `benchmarks` namespace)."""
    code = (
        "import importlib.util as u\n"
        "import calt_env.baselines\n"
        "for name in ('baselines', 'train', 'benchmarks', 'tools'):\n"
        "    spec = u.find_spec(name)\n"
        "    print(name, [] if spec is None else list(spec.submodule_search_locations or []))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    for line in out.stdout.strip().splitlines():
        name, locations = line.split(" ", 1)
        assert str(ROOT / name) not in locations, line
