"""The frozen runtime and format-2 checkpoints: the same control as DMRAC's frozen mode, on
numpy alone; checkpoints that do not match, or hold a non-finite weight, are refused with
the key; the torch format 1 is still read for training and converted on request."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from dmrac.adaptive.checkpoint import (
    FORMAT,
    CheckpointError,
    file_format,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from dmrac.adaptive.config import AdaptiveConfig, BufferConfig, NetworkConfig, TrainerConfig
from dmrac.adaptive.controllers import make_controller
from dmrac.adaptive.frozen import load_frozen
from tests.adaptive.wing_rock import DT, PLANT, config, fly, step_commands

#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = pytest.mark.xdist_group(__name__)

INPUTS = {"configuration": "attitude", "position_input": None}


def small(**changes) -> AdaptiveConfig:
    """The wing-rock config with a small network (its features are closer together: a
    finer kernel test lets enough points into the buffer) and short rounds."""
    network = NetworkConfig(hidden=(16, 8), input_scale=(1.0, 2.0), seed=3)
    trainer = TrainerConfig(optimizer="adam", lr=1e-3, epochs=10)
    buffer = BufferConfig(zeta_tol=0.0005)
    return config().replace(network=network, trainer=trainer, buffer=buffer).replace(**changes)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A DMRAC controller trained on wing rock, and its checkpoint."""
    controller = make_controller("dmrac", PLANT.A, PLANT.B, small())
    fly(controller, PLANT, step_commands(20.0, DT), DT)
    controller.close()
    assert controller.rounds.published >= 1
    path = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "wing_rock.ckpt", controller, INPUTS)
    return controller, path


def test_frozen_runtime_flies_what_dmrac_frozen_flies(trained):
    _, path = trained
    assert file_format(path) == FORMAT
    reference = make_controller("dmrac", PLANT.A, PLANT.B, small(frozen=True))
    load_checkpoint(path, reference, INPUTS)
    frozen = load_frozen(path, PLANT.A, PLANT.B, small(frozen=True), inputs=INPUTS)
    rng = np.random.default_rng(1)
    x0 = np.array([0.1, 0.0])
    reference.reset(x0)
    frozen.reset(x0)
    for k in range(200):
        x = rng.uniform(-1.0, 1.0, 2)
        r = np.array([np.sin(0.05 * k)])
        np.testing.assert_allclose(
            frozen.step(x, r, DT), reference.step(x, r, DT), rtol=1e-12, atol=1e-12
        )
    np.testing.assert_allclose(frozen.nu_ad, reference.nu_ad, rtol=1e-12, atol=1e-12)
    assert frozen.internals()["frozen_round"] == reference.snapshot.round_index >= 1
    reference.close()


def test_frozen_runtime_imports_neither_torch_nor_numba(trained):
    _, path = trained
    code = (
        "import sys, numpy as np\n"
        "from dmrac.adaptive.config import AdaptiveConfig, NetworkConfig\n"
        "from dmrac.adaptive.frozen import load_frozen\n"
        "cfg = AdaptiveConfig(network=NetworkConfig(hidden=(16, 8), input_scale=(1.0, 2.0)))\n"
        "A = np.array([[0.0, 1.0], [0.0, 0.0]]); B = np.array([[0.0], [1.0]])\n"
        f"c = load_frozen({str(path)!r}, A, B, cfg.replace(frozen=True))\n"
        "c.step(np.array([0.1, 0.2]), np.zeros(1), 0.05)\n"
        "print(sorted(m for m in ('torch', 'numba') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def _rewrite(path, out, **arrays):
    """A copy of the checkpoint at ``path`` with some arrays replaced."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: np.array(z[k]) for k in z.files}
    data.update(arrays)
    with out.open("wb") as f:
        np.savez(f, **data)
    return out


def test_non_finite_weights_and_mismatches_are_refused_with_the_key(trained, tmp_path):
    _, path = trained
    with np.load(path) as z:
        weight = np.array(z["layer1.weight"])
    weight[2, 3] = np.nan
    bad = _rewrite(path, tmp_path / "nan.ckpt", **{"layer1.weight": weight})
    with pytest.raises(CheckpointError, match=r"layer1\.weight holds 1 non-finite weight"):
        load_frozen(bad, PLANT.A, PLANT.B, small(frozen=True))
    with pytest.raises(CheckpointError, match=r"theta_n has shape \[3, 1\]"):
        read_checkpoint(_rewrite(path, tmp_path / "shape.ckpt", theta_n=np.zeros((3, 1))))
    cases = [
        (small(network=NetworkConfig(hidden=(32, 8), input_scale=(1.0, 2.0))),
         r"hidden: checkpoint \[16, 8\] vs configuration \[32, 8\] \(adaptive.network.hidden\)"),
        (small(network=NetworkConfig(hidden=(16, 8), activation="relu", input_scale=(1.0, 2.0))),
         r"activation: checkpoint 'tanh' vs configuration 'relu'"),
        (small(network=NetworkConfig(hidden=(16, 8), input_scale=(1.0, 3.0))),
         r"adaptive.network.input_scale: checkpoint \[1.0, 2.0\] vs configuration \[1.0, 3.0\]"),
    ]  # fmt: skip
    for cfg, message in cases:
        with pytest.raises(CheckpointError, match=message):
            load_frozen(path, PLANT.A, PLANT.B, cfg.replace(frozen=True))
    other = {"configuration": "position", "position_input": ["velocity"]}
    with pytest.raises(CheckpointError, match=r"controller.configuration: checkpoint 'attitude'"):
        load_frozen(path, PLANT.A, PLANT.B, small(frozen=True), inputs=other)
    with pytest.raises(CheckpointError, match="no such file"):
        load_frozen(tmp_path / "missing.ckpt", PLANT.A, PLANT.B, small(frozen=True))
    (tmp_path / "junk.ckpt").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(CheckpointError, match="unreadable"):
        load_frozen(tmp_path / "junk.ckpt", PLANT.A, PLANT.B, small(frozen=True))


def test_format_1_is_read_for_training_refused_frozen_and_converted(trained, tmp_path):
    controller, _ = trained
    legacy = tmp_path / "legacy.pt"
    torch.save(  # what format 1 wrote: the controller's torch state and its architecture
        {
            "format": 1,
            "architecture": {"n": 2, "m": 1, "hidden": [16, 8], "activation": "tanh"},
            "config": controller.config.to_dict(),
            "state": controller.state_dict(),
        },
        legacy,
    )
    assert file_format(legacy) == 1
    with pytest.raises(CheckpointError, match=r"format 1 .*'python -m dmrac.adaptive.checkpoint "):
        load_frozen(legacy, PLANT.A, PLANT.B, small(frozen=True))
    restored = make_controller("dmrac", PLANT.A, PLANT.B, small(frozen=True))
    load_checkpoint(legacy, restored)
    np.testing.assert_allclose(restored.snapshot.theta_n, controller.snapshot.theta_n)
    done = subprocess.run(
        [sys.executable, "-m", "dmrac.adaptive.checkpoint", str(legacy)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert file_format(legacy) == FORMAT
    frozen = load_frozen(legacy, PLANT.A, PLANT.B, small(frozen=True))
    np.testing.assert_allclose(frozen.W, controller.snapshot.theta_n)
    restored.close()
