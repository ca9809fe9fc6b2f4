"""PX4 instance numbers (dmrac.realsitl.launch): one that a running PX4 server holds (its
POSIX lock on /tmp/px4_lock-N, taken here by a real second process) or another launcher
claims is never picked; a PX4 started on it would stop at "PX4 server already running"."""

from __future__ import annotations

import os
import subprocess
import sys

from dmrac.realsitl import launch

#: a stand-in for PX4's server: the same lock on the same file, held until stdin closes
SERVER = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o666)
fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("locked", flush=True)
sys.stdin.read()
"""


def test_an_instance_a_px4_server_holds_is_skipped():
    instance, claim = launch._px4_instance()
    os.close(claim)
    server = subprocess.Popen(
        [sys.executable, "-c", SERVER, f"{launch.PX4_LOCK_PREFIX}{instance}"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert server.stdout.readline().strip() == "locked"
        assert launch._px4_server_running(instance)
        other, claim = launch._px4_instance()
        os.close(claim)
        assert other != instance
    finally:
        server.communicate("", timeout=10)
    assert not launch._px4_server_running(instance)


def test_instances_claimed_at_once_are_distinct():
    claims = [launch._px4_instance() for _ in range(3)]
    try:
        assert len({instance for instance, _ in claims}) == 3
    finally:
        for _, fd in claims:
            os.close(fd)
