"""Where the real autopilot SITL builds are, and how one is made from a source checkout.

A build is looked for, in this order, at ``$DMRAC_PX4_SITL`` / ``$DMRAC_ARDUPILOT_SITL`` (a
build folder of this module's layout, or PX4's ``build/px4_sitl_*`` folder / ArduPilot's
``arducopter`` binary) and in the cache folder (``$DMRAC_AUTOPILOT_CACHE``, default
``~/.cache/dmrac/autopilots``):

  CACHE/px4/bin/px4, CACHE/px4/etc/       PX4 SITL (SIH runs inside it: no Gazebo)
  CACHE/ardupilot/bin/arducopter          ArduCopter SITL (its built-in multicopter model)
  CACHE/ardupilot/copter.parm             the defaults its autotest flies with
  CACHE/*/BUILD.json                      source, commit, build time

``build_px4`` / ``build_ardupilot`` build a user's checkout (``git clone --recursive`` of
PX4-Autopilot or ardupilot) with the autopilot's own build system and copy the result there;
the tools they need go into ``CACHE/buildenv`` (a virtual environment), never into the
project's. Nothing of an autopilot's source or binary is part of this project.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from dmrac.errors import UserError

CACHE_ENV = "DMRAC_AUTOPILOT_CACHE"
PX4_ENV = "DMRAC_PX4_SITL"
ARDUPILOT_ENV = "DMRAC_ARDUPILOT_SITL"
#: the PX4 board label built here: px4_sitl_default without the modules a headless SIH
#: flight never runs and whose dependencies (Gazebo, Micro XRCE-DDS, a CMSIS DSP table) a
#: plain checkout may not have
PX4_LABEL = "dmrac"
PX4_DISABLED = (
    "CONFIG_MODULES_UXRCE_DDS_CLIENT",
    "CONFIG_MODULES_GYRO_FFT",
    "CONFIG_MODULES_SIMULATION_GZ_MSGS",
    "CONFIG_MODULES_SIMULATION_GZ_BRIDGE",
    "CONFIG_MODULES_SIMULATION_GZ_PLUGINS",
)
#: Python packages the two build systems import (empy 3: PX4's and ArduPilot's generators
#: use its v3 API)
BUILD_TOOLS = (
    "empy==3.3.4",
    "jinja2",
    "pyyaml",
    "kconfiglib",
    "pyros-genmsg",
    "jsonschema",
    "future",
    "numpy",
    "packaging",
    "toml",
    "lxml",
    "psutil",
    "pexpect",
    "pymavlink",
    "dronecan",
    "intelhex",
    "pyserial",
)


class BuildError(UserError):
    """A build is missing or could not be made."""


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "dmrac" / "autopilots")


@dataclass(frozen=True)
class Px4Build:
    """``bin/px4`` and the ``etc`` ROMFS it boots from."""

    root: Path

    @property
    def binary(self) -> Path:
        return self.root / "bin" / "px4"

    @property
    def etc(self) -> Path:
        return self.root / "etc"

    def ok(self) -> bool:
        return self.binary.is_file() and (self.etc / "init.d-posix" / "rcS").is_file()


@dataclass(frozen=True)
class ArduPilotBuild:
    """The ``arducopter`` SITL binary and the default parameters it flies with."""

    binary: Path
    defaults: Path | None

    def ok(self) -> bool:
        return self.binary.is_file() and os.access(self.binary, os.X_OK)


def find_px4() -> Px4Build | None:
    """The PX4 build named by ``$DMRAC_PX4_SITL``, else the cache's, else None."""
    named = os.environ.get(PX4_ENV)
    candidates = [Path(named)] if named else []
    candidates.append(cache_dir() / "px4")
    for path in candidates:
        if path.is_file():  # the px4 binary itself
            path = path.parent.parent
        build = Px4Build(path)
        if build.ok():
            return build
    return None


def find_ardupilot() -> ArduPilotBuild | None:
    """The ArduCopter build named by ``$DMRAC_ARDUPILOT_SITL``, else the cache's, else None."""
    named = os.environ.get(ARDUPILOT_ENV)
    candidates = [Path(named)] if named else []
    candidates.append(cache_dir() / "ardupilot")
    for path in candidates:
        binary = path if path.is_file() else path / "bin" / "arducopter"
        build = ArduPilotBuild(binary, _copter_defaults(binary))
        if build.ok():
            return build
    return None


def _copter_defaults(binary: Path) -> Path | None:
    """copter.parm beside a cached build, or in the checkout a build/sitl/bin binary is in."""
    beside = binary.parent.parent / "copter.parm"
    if beside.is_file():
        return beside
    parents = binary.parents
    if len(parents) > 3:
        in_source = parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
        if in_source.is_file():
            return in_source
    return None


# -- building -------------------------------------------------------------------------------


def _tools_env(cache: Path) -> dict[str, str]:
    """PATH with the build tools' virtual environment first (made on first use)."""
    venv = cache / "buildenv"
    if not (venv / "bin" / "python").exists():
        _run([sys.executable, "-m", "venv", str(venv)], cache, "make the build tools' venv")
    marker = venv / ".tools"
    if not marker.exists() or marker.read_text() != "\n".join(BUILD_TOOLS):
        _run(
            [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", *BUILD_TOOLS],
            cache,
            "install the build tools",
        )
        marker.write_text("\n".join(BUILD_TOOLS))
    env = dict(os.environ)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    return env


def _run(cmd: list[str], cwd: Path, what: str, env: dict[str, str] | None = None, log=None):
    print(f"[{what}] {' '.join(cmd)}", file=sys.stderr, flush=True)
    result = subprocess.run(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)
    if result.returncode != 0:
        where = f"; log: {log.name}" if log is not None else ""
        raise BuildError(f"could not {what}: `{' '.join(cmd)}` exited {result.returncode}{where}")


def _commit(source: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _record(dest: Path, source: Path, seconds: float, extra: dict) -> None:
    info = {
        "source": str(source),
        "commit": _commit(source),
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "build_s": round(seconds, 1),
        **extra,
    }
    (dest / "BUILD.json").write_text(json.dumps(info, indent=1) + "\n")


def build_px4(source: Path, cache: Path | None = None, jobs: int | None = None) -> Px4Build:
    """``make px4_sitl_dmrac`` in a PX4-Autopilot checkout, copied to ``CACHE/px4``."""
    source, cache = Path(source).resolve(), cache or cache_dir()
    if not (source / "boards" / "px4" / "sitl" / "default.px4board").is_file():
        raise BuildError(f"{source}: not a PX4-Autopilot checkout (no boards/px4/sitl)")
    cache.mkdir(parents=True, exist_ok=True)
    env = _tools_env(cache)
    env["GIT_SUBMODULES_ARE_EVIL"] = "1"  # the checkout's submodules are as given
    if jobs:
        env["PX4_MAKE_ARGS"] = f"-j{jobs}"
    overlay = source / "boards" / "px4" / "sitl" / f"{PX4_LABEL}.px4board"
    overlay.write_text("".join(f"{name}=n\n" for name in PX4_DISABLED))
    t0 = time.monotonic()
    with (cache / "px4-build.log").open("w") as log:
        _run(["make", f"px4_sitl_{PX4_LABEL}"], source, "build PX4 SITL", env, log)
    built = source / "build" / f"px4_sitl_{PX4_LABEL}"
    dest = cache / "px4"
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir()
    shutil.copytree(built / "bin", dest / "bin", symlinks=True)
    shutil.copytree(built / "etc", dest / "etc", symlinks=True)
    _record(dest, source, time.monotonic() - t0, {"target": f"px4_sitl_{PX4_LABEL}"})
    build = Px4Build(dest)
    if not build.ok():
        raise BuildError(f"PX4 build at {built} lacks bin/px4 or etc/init.d-posix/rcS")
    return build


def build_ardupilot(
    source: Path, cache: Path | None = None, jobs: int | None = None
) -> ArduPilotBuild:
    """``waf configure --board sitl`` + ``waf copter`` in an ardupilot checkout, copied to
    ``CACHE/ardupilot``."""
    source, cache = Path(source).resolve(), cache or cache_dir()
    if not (source / "waf").is_file() or not (source / "ArduCopter").is_dir():
        raise BuildError(f"{source}: not an ardupilot checkout (no waf / ArduCopter)")
    cache.mkdir(parents=True, exist_ok=True)
    env = _tools_env(cache)
    py = str(cache / "buildenv" / "bin" / "python")
    t0 = time.monotonic()
    with (cache / "ardupilot-build.log").open("w") as log:
        configure = [py, "waf", "configure", "--board", "sitl", "--disable-networking"]
        _run([*configure, "--no-submodule-update"], source, "configure ArduCopter SITL", env, log)
        build = [py, "waf", "copter", f"-j{jobs or os.cpu_count() or 2}"]
        _run(build, source, "build ArduCopter SITL", env, log)
    dest = cache / "ardupilot"
    (dest / "bin").mkdir(parents=True, exist_ok=True)
    shutil.copy2(source / "build" / "sitl" / "bin" / "arducopter", dest / "bin" / "arducopter")
    shutil.copy2(source / "Tools" / "autotest" / "default_params" / "copter.parm", dest)
    _record(dest, source, time.monotonic() - t0, {"target": "sitl copter"})
    return ArduPilotBuild(dest / "bin" / "arducopter", dest / "copter.parm")
