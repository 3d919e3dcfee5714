"""The wheel's package list in pyproject.toml names every package folder, and only those."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _installed_name(folder: Path) -> str:
    parts = folder.relative_to(ROOT).parts
    if parts[0] == "drivers":  # the folder drivers/ installs as gs_drivers
        parts = ("gs_drivers", *parts[1:])
    return ".".join(parts)


def test_every_package_folder_is_listed_for_the_wheel_and_every_listed_package_exists():
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    found = {
        _installed_name(p.parent) for top in ("groundstation", "drivers") for p in (ROOT / top).rglob("__init__.py")
    }
    data = {name for name in listed if name.startswith("groundstation.defaults")}  # config/, shipped as data
    assert found == listed - data
    assert setuptools["package-dir"] == {"gs_drivers": "drivers", "groundstation.defaults": "config"}
    assert (ROOT / "config" / "default.yaml").is_file() and (ROOT / "config" / "scenarios").is_dir()


def test_every_data_file_the_packages_read_is_declared_as_package_data():
    """Non-Python files inside a package folder (the simulated Crazyflie's firmware tables, the .proto)
    ship only if package-data names them; the wheel test that proves it end to end runs with -m slow."""
    from fnmatch import fnmatch

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = setuptools["package-data"]
    for top in ("groundstation", "drivers"):
        for f in (ROOT / top).rglob("*"):
            if not f.is_file() or f.suffix in (".py", ".pyc") or "__pycache__" in f.parts or f.suffix.startswith(".nb"):
                continue
            owner = f.parent
            while not (owner / "__init__.py").is_file():
                owner = owner.parent
            rel = f.relative_to(owner).as_posix()
            patterns = declared.get(_installed_name(owner), [])
            assert any(fnmatch(rel, p) for p in patterns), f"{f.relative_to(ROOT)} is not in package-data"
