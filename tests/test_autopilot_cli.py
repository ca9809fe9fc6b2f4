"""``dmrac autopilot run``'s arguments: a malformed ``--param`` or a ``--model`` PX4 has no
use for is refused with the value named, before any autopilot is started."""

from __future__ import annotations

import pytest

from dmrac.cli import main
from dmrac.errors import UserError
from dmrac.realsitl.cli import parse_params


def test_params_are_name_number_pairs():
    assert parse_params(["SIH_MASS=1.3", "FRAME_CLASS=2"]) == {"SIH_MASS": 1.3, "FRAME_CLASS": 2.0}
    for bad in ("SIH_MASS", "SIH_MASS=heavy", "=1.0"):
        with pytest.raises(UserError, match=f"--param {bad!r}"):
            parse_params([bad])


def test_px4_refuses_a_model_and_a_bad_param_before_starting(tmp_path, capsys):
    out = tmp_path / "ap"
    assert main(["autopilot", "run", "px4", "--model", "hexa", "--out", str(out)]) == 2
    assert "--model 'hexa'" in capsys.readouterr().err
    assert (
        main(["autopilot", "run", "ardupilot", "--param", "FRAME_CLASS=x", "--out", str(out)]) == 2
    )
    assert "--param 'FRAME_CLASS=x'" in capsys.readouterr().err
    assert not out.exists()
