"""`dmrac bench --only PART --quick`: each part runs and reports every figure it registers
(the keys and that they are numbers, never their values: those depend on the machine)."""

from __future__ import annotations

import importlib
import json
import math

import pytest

from dmrac.bench import BENCHES
from dmrac.cli import main

#: parts whose quick run takes long: closed-loop flights (companion, about 20 s here;
#: companion_memory, two flights in about 10 s; companion_flood, two real-time hovers in
#: about 50 s) and training rounds in a child process (adaptive, about 10 s)
SLOW_PARTS = {"companion", "adaptive", "companion_memory", "companion_flood"}
#: a part that reports other keys than it registers (the check below must refuse it)
FIGURES = ("registered_figure",)


def _registered(part: str) -> tuple[str, ...]:
    return importlib.import_module(BENCHES[part].split(":")[0]).FIGURES


@pytest.mark.parametrize(
    "part", [pytest.param(p, marks=pytest.mark.slow) if p in SLOW_PARTS else p for p in BENCHES]
)
def test_each_part_reports_every_figure_it_registers(part, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--only", part, "--quick", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    registered = _registered(part)
    assert registered and len(set(registered)) == len(registered)
    assert set(figures) == {*registered, "machine"}
    for key in registered:
        assert isinstance(figures[key], float) and math.isfinite(figures[key]), key
    printed = capsys.readouterr().out
    assert all(key in printed for key in registered)


def _misreporting_bench(quick: bool = False) -> dict[str, float]:
    return {"unregistered_figure": 1.0}


def test_a_part_that_reports_unregistered_figures_is_refused(monkeypatch):
    monkeypatch.setitem(BENCHES, "misreporting", f"{__name__}:_misreporting_bench")
    with pytest.raises(RuntimeError, match="misreporting.*registered_figure.*unregistered_figure"):
        main(["bench", "--only", "misreporting"])
