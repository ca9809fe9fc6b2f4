"""Issue 14's done-when, as a user meets it: from an empty directory, install the package,
then run pytest on test files that use only the ``dmrac_sitl`` fixture, MAVSDK and pymavlink.

1. build a wheel of this working tree (what ``pip install dmrac`` would fetch);
2. make a fresh virtual environment and ``pip install`` the wheel into it;
3. copy ``examples/testing/`` into an empty directory and run ``python -m pytest`` there
   with the new environment: no conftest, no repository on the path, the plugin found
   through its entry point.

The new environment reuses the packages of the one running this suite (a ``.pth`` line
pointing at its site-packages) and installs with ``--no-index``: pip still checks every
requirement of the wheel against what is installed, without the network. A clean install
(torch, numba, scipy, MAVSDK ... into an empty venv) took 2 min 15 s and 1.6 GB here and
needs the registries; see docs/testing.md for the full user flow.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples" / "testing"
INSTALL_TIMEOUT_S = 300
RUN_TIMEOUT_S = 400


def _run(cmd, cwd, env=None, timeout=INSTALL_TIMEOUT_S) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert done.returncode == 0, f"{cmd} failed:\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}"
    return done


def build_wheel(tmp: Path) -> Path:
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(
        REPO / "dmrac", src / "dmrac", ignore=shutil.ignore_patterns("__pycache__", "*.nb[ic]")
    )
    wheels = tmp / "wheels"
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "-w", wheels, src],
        cwd=tmp,
    )  # fmt: skip
    (wheel,) = wheels.glob("dmrac-*.whl")
    return wheel


def fresh_venv(tmp: Path) -> Path:
    venv = tmp / "venv"
    _run([sys._base_executable, "-m", "venv", "--without-pip", venv], cwd=tmp)
    python = venv / "bin" / "python"
    site = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp
    ).stdout.strip()
    Path(site, "reuse-dev-packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


@pytest.mark.slow
@pytest.mark.timeout(INSTALL_TIMEOUT_S + RUN_TIMEOUT_S + 60)
def test_install_then_pytest_from_an_empty_directory(tmp_path):
    wheel = build_wheel(tmp_path)
    python = fresh_venv(tmp_path)
    _run([python, "-m", "pip", "install", "-q", "--no-index", "--no-build-isolation", wheel],
         cwd=tmp_path)  # fmt: skip

    user = tmp_path / "user"
    user.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYTEST"))}
    env["MPLBACKEND"] = "Agg"
    where = _run(
        [python, "-c", "import dmrac, importlib.util as u; print(dmrac.__file__); "
         "print(u.find_spec('tests'))"],
        cwd=user, env=env,
    ).stdout.split()  # fmt: skip
    assert Path(where[0]).is_relative_to(tmp_path / "venv"), where
    assert where[1] == "None", "the repository's tests/ must not be importable"

    for example in sorted(EXAMPLES.glob("*.py")):
        shutil.copy2(example, user / example.name)
    done = subprocess.run(
        [str(python), "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rA"],
        cwd=user, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
    )  # fmt: skip
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-6000:]
    assert "4 passed" in out, out[-6000:]
    for name in ("test_mavsdk_square.py", "test_pymavlink_hover.py", "test_failsafe.py"):
        assert f"PASSED {name}::" in out, out[-6000:]
