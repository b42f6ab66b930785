"""The wheel carries the firmware profiles: build it from a copy of the tree, install it into
a fresh venv (no deps, system site packages for numpy etc.), and list the profiles from there."""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_wheel_ships_profiles(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for d in ("tiltd", "sim", "firmware_profiles"):
        shutil.copytree(ROOT / d, src / d, ignore=ignore)
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir",
                    str(dist), str(src)], check=True, capture_output=True, timeout=240)
    wheel = next(dist.glob("tiltd-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "tiltd/firmware_profiles/ht8108-j6-mit.toml" in names
    assert "tiltd_sim/__init__.py" in names and "tiltd/motor/codec/mit.py" in names

    env = tmp_path / "venv"
    venv.create(env, system_site_packages=True, with_pip=True)
    py = env / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                    str(wheel)], check=True, capture_output=True, timeout=120)
    code = ("import tiltd.motor.profiles as p, sys; assert 'site-packages' in p.__file__, p.__file__; "
            "names = p.list_profiles(); print(','.join(names)); "
            "prof = p.load_profile('ht8108-j6-nc'); assert prof.family == 'nc'")
    out = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, timeout=60)
    assert out.stdout.strip().split(",") == ["ht8108-j6-mit", "ht8108-j6-mit-t8",
                                             "ht8108-j6-nc"]
