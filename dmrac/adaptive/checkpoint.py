"""DMRAC checkpoints: the published network (with its input normalisation), W, the
architecture and the config, in one numpy ``.npz`` file that needs no torch to read.

Format 2 (written here): an uncompressed npz, loaded with ``allow_pickle=False`` (arrays
and one JSON string, nothing executable):

  meta               JSON: format, architecture {n, m, hidden, activation}, the adaptive
                     config, the round the weights are from, and (when the companion saved
                     it) what the network's input z is: {configuration, position_input}
  layer{i}.weight    hidden layer i (h_i x h_{i-1}) and its bias (h_i), float64 copies of
  layer{i}.bias      the trained float32 weights
  theta_n            the last layer on Phi = [h_last, 1] (k x m)
  offset, scale      the input normalisation x_bar = (x - offset) / scale (n)
  inv_scale          1 / scale as the control path computes it (n)
  W                  D-MRGeN's weights when saved (k x m)

Format 1 (a ``torch.save`` pickle of tensors, before this one) is still read by
:func:`load_checkpoint` (torch is there when a DMRAC controller trains); the torch-free
reader refuses it and says how to convert it (``python -m dmrac.adaptive.checkpoint
FILE`` rewrites it as format 2).

A checkpoint is checked when it is read: every array finite, the shapes those of its
architecture; and against the flight's configuration when it is loaded: a difference is
refused naming the key (:func:`check_matches`). Written atomically: to a temporary file in
the target directory, flushed and fsynced, then renamed over the target.
"""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dmrac.adaptive.config import broadcast
from dmrac.errors import UserError

if TYPE_CHECKING:
    from dmrac.adaptive.config import AdaptiveConfig
    from dmrac.adaptive.controllers import DMRACController

FORMAT = 2
LEGACY_FORMAT = 1
_ZIP_MAGIC = b"PK\x03\x04"


class CheckpointError(UserError):
    """A checkpoint that is missing, unreadable, non-finite or for another network."""


@dataclass(frozen=True)
class Checkpoint:
    """A format-2 checkpoint as plain arrays (read-only)."""

    path: Path
    architecture: dict[str, Any]  # n, m, hidden, activation
    config: dict[str, Any]  # the adaptive config it was trained with
    round_index: int
    inputs: dict[str, Any] | None  # {configuration, position_input} or None
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    theta_n: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    inv_scale: np.ndarray
    W: np.ndarray


# -- writing -------------------------------------------------------------------------------


def save_checkpoint(
    path: str | Path, controller: DMRACController, inputs: dict[str, Any] | None = None
) -> Path:
    """Write ``controller``'s published network and W; ``inputs`` records what its input z
    is (the companion's :attr:`ControllerConfig.adaptive_inputs`)."""
    snapshot = controller.snapshot
    net = controller.net
    arrays: dict[str, np.ndarray] = {}
    for i, (weight, bias) in enumerate(snapshot.layers):
        arrays[f"layer{i}.weight"] = weight
        arrays[f"layer{i}.bias"] = bias
    arrays["theta_n"] = snapshot.theta_n
    arrays["offset"] = snapshot.offset
    arrays["inv_scale"] = snapshot.inv_scale
    arrays["scale"] = net.scale.numpy().astype(float)
    arrays["W"] = np.asarray(controller.W, dtype=float)
    meta = {
        "format": FORMAT,
        "architecture": architecture_of(controller),
        "config": controller.config.to_dict(),
        "round": int(snapshot.round_index),
        "inputs": inputs,
    }
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    return _atomic_write(Path(path), buf.getvalue())


def architecture_of(controller: DMRACController) -> dict[str, Any]:
    net = controller.net
    return {"n": net.n, "m": net.m, "hidden": list(net.hidden), "activation": net.activation}


def _atomic_write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# -- reading (numpy only) ---------------------------------------------------------------------


def file_format(path: str | Path) -> int:
    """FORMAT for an npz checkpoint, LEGACY_FORMAT for anything else that exists."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(len(_ZIP_MAGIC))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable ({exc})") from None
    if head != _ZIP_MAGIC:
        return LEGACY_FORMAT
    try:  # torch.save also writes a zip: it holds data.pkl, an npz never does
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except zipfile.BadZipFile as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable ({exc})") from None
    return FORMAT if "meta.npy" in names else LEGACY_FORMAT


def read_checkpoint(path: str | Path) -> Checkpoint:
    """The checkpoint at ``path`` (format 2), checked: shapes and finite weights."""
    path = Path(path)
    if file_format(path) == LEGACY_FORMAT:
        raise CheckpointError(
            f"checkpoint {path}: format {LEGACY_FORMAT} (torch tensors only); the torch-free "
            f"runtime reads format {FORMAT}: convert it with "
            f"'python -m dmrac.adaptive.checkpoint {path}' (needs torch)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path}: unreadable ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a dmrac checkpoint of format {FORMAT}")
    arch = meta.get("architecture")
    if not isinstance(arch, dict) or not {"n", "m", "hidden", "activation"} <= arch.keys():
        raise CheckpointError(f"checkpoint {path}: meta.architecture incomplete: {arch!r}")
    n, m, hidden = int(arch["n"]), int(arch["m"]), [int(h) for h in arch["hidden"]]
    expected: dict[str, tuple[int, ...]] = {}
    width = n
    for i, h in enumerate(hidden):
        expected[f"layer{i}.weight"] = (h, width)
        expected[f"layer{i}.bias"] = (h,)
        width = h
    expected.update(
        theta_n=(width + 1, m), offset=(n,), scale=(n,), inv_scale=(n,), W=(width + 1, m)
    )
    for key, shape in expected.items():
        if key not in arrays:
            raise CheckpointError(f"checkpoint {path}: no array {key!r}")
        a = arrays[key]
        if a.shape != shape:
            raise CheckpointError(
                f"checkpoint {path}: {key} has shape {list(a.shape)}, its architecture "
                f"says {list(shape)}"
            )
        if not np.issubdtype(a.dtype, np.floating):
            raise CheckpointError(f"checkpoint {path}: {key} is {a.dtype}, not floating point")
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        if bad:
            raise CheckpointError(
                f"checkpoint {path}: {key} holds {bad} non-finite weight(s) of {a.size}"
            )
    frozen = {k: _read_only(arrays[k]) for k in expected}
    return Checkpoint(
        path=path,
        architecture={"n": n, "m": m, "hidden": hidden, "activation": str(arch["activation"])},
        config=meta.get("config") or {},
        round_index=int(meta.get("round", 0)),
        inputs=meta.get("inputs"),
        layers=tuple(
            (frozen[f"layer{i}.weight"], frozen[f"layer{i}.bias"]) for i in range(len(hidden))
        ),
        theta_n=frozen["theta_n"],
        offset=frozen["offset"],
        scale=frozen["scale"],
        inv_scale=frozen["inv_scale"],
        W=frozen["W"],
    )


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def check_matches(
    ckpt: Checkpoint,
    config: AdaptiveConfig,
    n: int,
    m: int,
    inputs: dict[str, Any] | None = None,
) -> None:
    """Refuse ``ckpt`` unless it is the network ``config`` describes for input size ``n`` and
    output size ``m`` (and, where both say, the same input z): the message names the
    first key that differs."""
    net = config.network
    ours = {"n": n, "m": m, "hidden": list(net.hidden), "activation": net.activation}
    _check_architecture(ckpt.path, ckpt.architecture, ours)
    for key, saved in (("input_offset", ckpt.offset), ("input_scale", ckpt.scale)):
        wanted = np.array(broadcast(f"adaptive.network.{key}", getattr(net, key), n), float)
        if not np.allclose(saved, wanted, rtol=1e-6, atol=1e-9):
            raise CheckpointError(
                f"checkpoint {ckpt.path}: adaptive.network.{key}: checkpoint "
                f"{np.round(saved, 6).tolist()} vs configuration {wanted.tolist()}"
            )
    if inputs is not None and ckpt.inputs is not None:
        for key, value in inputs.items():
            if ckpt.inputs.get(key) != value:
                raise CheckpointError(
                    f"checkpoint {ckpt.path}: controller.{key}: checkpoint "
                    f"{ckpt.inputs.get(key)!r} vs configuration {value!r} (the network was "
                    "trained on another input z)"
                )


#: what each architecture key is in the configuration
_ARCHITECTURE_KEYS = {
    "n": "the adaptive input z's size",
    "m": "the control's size",
    "hidden": "adaptive.network.hidden",
    "activation": "adaptive.network.activation",
}


def _check_architecture(path: Path, saved: dict[str, Any], ours: dict[str, Any]) -> None:
    diffs = [
        f"{k}: checkpoint {saved.get(k)!r} vs configuration {ours[k]!r} ({_ARCHITECTURE_KEYS[k]})"
        for k in ours
        if saved.get(k) != ours[k]
    ]
    if diffs:
        raise CheckpointError(f"checkpoint {path}: architecture mismatch ({'; '.join(diffs)})")


# -- the training side (torch) ----------------------------------------------------------------


def load_checkpoint(
    path: str | Path, controller: DMRACController, inputs: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Load weights and W into ``controller``; returns the checkpoint's config (as a dict).
    Reads format 2 and the older torch format 1."""
    if file_format(path) == LEGACY_FORMAT:
        return _load_legacy(Path(path), controller)
    ckpt = read_checkpoint(path)
    check_matches(ckpt, controller.config, controller.net.n, controller.net.m, inputs)
    controller.load_state_dict(_state_of(ckpt, controller))
    return ckpt.config


def _state_of(ckpt: Checkpoint, controller: DMRACController) -> dict[str, Any]:
    """``ckpt`` as :meth:`DMRACController.state_dict` has it (torch tensors)."""
    import torch

    from dmrac.adaptive.network import FeatureSnapshot

    snapshot = FeatureSnapshot(
        ckpt.layers, ckpt.architecture["activation"], ckpt.offset, ckpt.inv_scale, ckpt.theta_n,
        ckpt.round_index,
    )  # fmt: skip
    net = controller.net.state_from_snapshot(snapshot)
    return {"net": net, "W": torch.from_numpy(ckpt.W.copy()), "round": ckpt.round_index}


def _load_legacy(path: Path, controller: DMRACController) -> dict[str, Any]:
    payload = _read_legacy(path)
    _check_architecture(path, payload["architecture"], architecture_of(controller))
    controller.load_state_dict(payload["state"])
    return payload["config"]


def _read_legacy(path: Path) -> dict[str, Any]:
    import torch

    try:
        payload = torch.load(path, weights_only=True)
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path}: unreadable ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != LEGACY_FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a dmrac checkpoint")
    return payload


def upgrade(path: str | Path) -> Path:
    """Rewrite a format-1 checkpoint as format 2, in place (atomically)."""
    from dmrac.adaptive.config import AdaptiveConfig
    from dmrac.adaptive.controllers import DMRACController

    path = Path(path)
    if file_format(path) == FORMAT:
        return path
    payload = _read_legacy(path)
    arch = payload["architecture"]
    config = AdaptiveConfig.from_dict(payload["config"]).replace(frozen=True)
    n, m = int(arch["n"]), int(arch["m"])
    # the plant of the law is not in the file and not needed: a double integrator per input
    A, B = np.zeros((2 * m, 2 * m)), np.zeros((2 * m, m))
    A[:m, m:], B[m:] = np.eye(m), np.eye(m)
    controller = DMRACController(A, B, config, n_z=n)
    try:
        controller.load_state_dict(payload["state"])
        controller.W = payload["state"]["W"].numpy().copy()
        return save_checkpoint(path, controller)
    finally:
        controller.close()


if __name__ == "__main__":
    for name in sys.argv[1:]:
        print(f"{upgrade(name)}: format {FORMAT}")
