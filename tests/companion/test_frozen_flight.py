"""``dmrac fly --frozen CHECKPOINT``: a network trained in a DMRAC flight against the plant,
flown frozen by a companion process in which torch cannot be imported (an import hook
refuses it) and is absent from ``sys.modules`` after preflight and the flight."""

from __future__ import annotations

import json
import subprocess
import sys

from dmrac.adaptive.checkpoint import FORMAT, file_format
from dmrac.companion.runner import CHECKPOINT_NAME, fly
from tests.support import truth_of

#: runs ``dmrac`` commands (argv lists, one per line of stdin as JSON) with torch refused,
#: then reports which heavy modules were loaded
TORCH_FREE = """
import json, sys
class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is refused on the frozen path: " + name)
sys.meta_path.insert(0, NoTorch())
from dmrac.cli import main
codes = [main(json.loads(line)) for line in sys.stdin if line.strip()]
print(json.dumps({"codes": codes, "loaded": [m for m in ("torch", "numba") if m in sys.modules]}))
"""


def torch_free(*commands: list[str]) -> tuple[dict, str, str]:
    """(the report, stdout, stderr) of ``commands`` run in one torch-free process."""
    done = subprocess.run(
        [sys.executable, "-c", TORCH_FREE],
        input="\n".join(json.dumps(c) for c in commands),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stdout, done.stderr


def test_trained_network_flies_frozen_without_torch(plant_link, tmp_path):
    plant, cfg = plant_link(
        controller__name="dmrac", trajectory__name="hover", trajectory__duration_s=8.0
    )
    record = fly(cfg, tmp_path / "training", truth=truth_of(plant))
    assert record.summary["outcome"] == "completed"
    checkpoint = tmp_path / "training" / CHECKPOINT_NAME
    assert record.summary["checkpoint"] == str(checkpoint)
    assert file_format(checkpoint) == FORMAT
    plant.stop()

    # a lockstep plant serves one client: preflight and the flight get one each (the
    # preflight's has booted a while ago: its arming checks pass)
    _, checked = plant_link(overrides={"px4": {"home_s": 0.1, "ready_s": 0.2}})
    _, cfg = plant_link()
    out = tmp_path / "runs"
    frozen = ["--frozen", str(checkpoint)]
    report, out_text, err = torch_free(
        ["preflight", "--connect", checked.link.url, *frozen, "--seconds", "1"],
        ["fly", "--connect", cfg.link.url, *frozen, "--trajectory", "circle", "--out", str(out)],
    )
    assert report["codes"] == [0, 0], err
    assert report["loaded"] == [], "torch and numba stay out of the frozen runtime"
    assert "completed: dmrac on circle" in err
    assert "control step              ok     dmrac (attitude, frozen): p50" in out_text
    (run_dir,) = out.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "completed" and "checkpoint" not in summary
    steps_names = list(__import__("numpy").load(run_dir / "steps.npz")["names"])
    assert "ctl_frozen_round" in steps_names  # the frozen runtime's internals were recorded


def test_a_checkpoint_for_another_network_is_refused_with_one_line(plant_link, tmp_path):
    plant, cfg = plant_link(controller__name="dmrac", adaptive__frozen=True)
    from dmrac.adaptive.checkpoint import save_checkpoint
    from dmrac.companion.inner_loop import FlightController

    small = cfg.with_values(adaptive__network={"hidden": [8]})
    controller = FlightController(small, 0.35)
    path = save_checkpoint(tmp_path / "small.ckpt", controller.dmrac)
    controller.close()
    done = subprocess.run(
        [sys.executable, "-m", "dmrac", "fly", "--connect", cfg.link.url, "--frozen", str(path),
         "--out", str(tmp_path / "runs")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    assert "architecture mismatch (hidden: checkpoint [8] vs configuration [200, 100]" in (
        done.stderr
    )
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
