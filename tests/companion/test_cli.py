"""``dmrac fly`` user errors: one clear line, non-zero exit, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support import free_udp_port


def dmrac(*args, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "dmrac", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize(
    ("args", "config", "message"),
    [
        (
            ["--trajectory", "spiral"],
            None,
            "unknown trajectory 'spiral'; known: hover, step, circle",
        ),
        (
            [],
            "[outer_loop]\nmax_tilt_deg = 95\n",
            "config outer_loop.max_tilt_deg: expected a number in [1, 80], got 95",
        ),
        (
            [],
            "[session]\nconnect_timeout_s = 1.0\n",
            "no HEARTBEAT from an autopilot at udpout://127.0.0.1:",
        ),
        (["--connect", "udpp://x:1"], None, "connection URL 'udpp://x:1': unknown scheme 'udpp'"),
    ],
)
def test_user_errors_exit_2_with_one_line(tmp_path, args, config, message):
    argv = ["fly", "--out", str(tmp_path / "runs"), *args]
    if config is not None:
        path = tmp_path / "c.toml"
        path.write_text(config)
        argv += ["--config", str(path)]
    if "--connect" not in argv:
        argv += ["--connect", f"udpout://127.0.0.1:{free_udp_port()}"]
    done = dmrac(*argv)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
