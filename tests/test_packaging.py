"""The wheel installs one namespace, ``twsbr``, and the command works from anywhere."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ["sysid", "fuzzy", "tuning", "datasets", "firmware", "cli"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(ROOT)],
        check=True,
        capture_output=True,
        cwd=tmp_path_factory.mktemp("build-cwd"),
    )
    (whl,) = out.glob("twsbr-*.whl")
    return whl


def _package_folders() -> dict[str, Path]:
    """Every folder of the source tree with an __init__.py, by its import name."""
    names = {"twsbr": ROOT / "twsbr"}
    for sub in SUBPACKAGES:
        names[f"twsbr.{sub}"] = ROOT / sub
    found = {}
    for name, folder in names.items():
        for init in folder.rglob("__init__.py"):
            rel = init.parent.relative_to(folder)
            dotted = ".".join([name, *rel.parts]) if rel.parts else name
            # twsbr/ contains only the root package and its own subfolders.
            found[dotted] = init.parent
    return found


def test_wheel_has_only_twsbr_and_every_package(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    top = {n.split("/")[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"twsbr"}, f"unexpected top-level entries: {sorted(top - dist_info)}"
    packaged = {str(Path(n).parent).replace("/", ".") for n in names if n.endswith("__init__.py")}
    missing = set(_package_folders()) - packaged
    assert not missing, f"packages missing from the wheel: {sorted(missing)}"


@pytest.mark.slow
def test_fresh_venv_install_runs_from_outside_the_repo(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], check=True, capture_output=True)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    res = subprocess.run([str(env_dir / "bin" / "twsbr"), "--help"], cwd=outside, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "identify" in res.stdout and "firmware" in res.stdout
    res = subprocess.run([str(py), "-m", "twsbr.cli", "--help"], cwd=outside, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    # Only twsbr is importable from the fresh environment, not generic names.
    code = (
        "import importlib.util, twsbr, sys;"
        "bad=[n for n in ('datasets','cli','fuzzy','sysid','tuning','firmware','plant') if importlib.util.find_spec(n)];"
        "print(twsbr.__file__); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([str(py), "-c", code], cwd=outside, env=env, capture_output=True, text=True)
    assert res.returncode == 0, f"generic top-level modules installed: {res.stdout} {res.stderr}"
    assert str(env_dir) in res.stdout
    site = next((env_dir / "lib").glob("python*/site-packages"))
    tops = {p.name for p in site.iterdir() if not p.name.endswith((".dist-info", ".pth")) and p.name != "__pycache__"}
    ours = {t for t in tops if (site / t / "__init__.py").exists() and t in {"twsbr", *SUBPACKAGES, "plant"}}
    assert ours == {"twsbr"}
