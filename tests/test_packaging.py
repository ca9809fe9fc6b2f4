"""The package as a user installs it: a wheel built from this tree, installed into a clean
venv, runs ``dmrac --version`` and finds its data files; its metadata asks for torch as a
lower bound only; ``dmrac fly --help`` names every connection form.

The clean venv has no pip and no packages of its own: the wheel goes in with the dev
venv's pip (``pip --python``), and the dependencies come from the dev venv's
site-packages through a .pth line (no second download or copy of numpy, torch, ...). A
.pth line adds a directory to sys.path without running the .pth files inside it, so the
dev venv's editable dmrac stays out: what runs is the wheel's copy.
"""

from __future__ import annotations

import email
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

import dmrac

#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = pytest.mark.xdist_group(__name__)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(out), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (built,) = out.glob("dmrac-*.whl")
    return built


def test_wheel_metadata_pins_nothing_a_board_brings(wheel):
    with zipfile.ZipFile(wheel) as z:
        meta_name = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        meta = email.message_from_bytes(z.read(meta_name))
        names = z.namelist()
    assert meta["Version"] == dmrac.__version__
    assert meta["Requires-Python"] == ">=3.10"
    requires = meta.get_all("Requires-Dist")
    torch = [r for r in requires if r.startswith("torch")]
    assert torch == ["torch>=2.4"], requires  # a lower bound: Jetson's own torch stays
    assert not [r for r in requires if "==" in r.split(";")[0]], requires  # no exact pins
    for data in ("dmrac/plant_sitl/scenarios/paper.toml", "dmrac/plant_sitl/model/iris.toml",
                 "dmrac/experiment/paper.toml"):  # fmt: skip
        assert data in names


def test_the_wheel_installs_into_a_clean_venv_and_runs(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    (Path(site) / "dev-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
         "--no-index", "-q", str(wheel)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    version = subprocess.run(
        [str(env_dir / "bin" / "dmrac"), "--version"], capture_output=True, text=True, timeout=60
    )
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == f"dmrac {dmrac.__version__}"
    where = subprocess.run(
        [str(python), "-c",
         "import dmrac, dmrac.plant_sitl as p; p.load_scenario('paper'); print(dmrac.__file__)"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,  # not the source tree
    )  # fmt: skip
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(env_dir)  # the wheel's copy, not the tree


def test_fly_help_names_every_connection_form():
    done = subprocess.run(
        [sys.executable, "-m", "dmrac", "fly", "--help"], capture_output=True, text=True
    )
    text = " ".join(done.stdout.split())
    for form in ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial:///dev/ttyACM0:921600"):
        assert form in text, form
    assert "baud" in text
