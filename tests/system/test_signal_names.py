"""Signals the trace contract types, or whose names the trace and its export use, are refused
at the first step in one line, in every mode (issue 34.3); a fault's line stays one short
line whatever the value (issue 34.9)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers.cosim import cosim

pytestmark = pytest.mark.system

PLUGIN = '''
class Signals:
    def __init__(self, setup):
        pass

    def step(self, obs):
        return {{"u": 0.0, {signals}}}
'''


def _scenario(folder: Path, signals: str) -> Path:
    folder.mkdir(parents=True)
    (folder / "signals.py").write_text(PLUGIN.format(signals=signals))
    scenario = folder / "user.toml"
    scenario.write_text('name = "user"\n[control]\nprotocol = "signals:Signals"\n')
    return scenario


def _refused(command: str, scenario: Path, out: Path) -> str:
    done = cosim(command, str(scenario), "--duration", "0.02", "--out", str(out), check=False)
    assert done.returncode == 1, done.stderr
    return done.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize(("signals", "said"), [
    ('"W": 1.0', "signal W is 1.0 (type float) at step 0 (t = 0 s): the trace types W as a list of numbers"),
    ('"e1": [1.0, 2.0]', "signal e1 is [1.0, 2.0] (type list) at step 0 (t = 0 s): the trace types e1 as "
                          "one number"),
    ('"f_hat": "x"', "signal f_hat is 'x' (type str) at step 0 (t = 0 s): not a finite number"),
    ('"node": 1.0', "signal name 'node' at step 0 (t = 0 s): a signal is named by a string other than"),
    ('"link_1_fate": 1.0', "signal name 'link_1_fate' at step 0"),
    ('"x": [1.0, 2.0], "x_1": 3.0', "signal name 'x_1' at step 0 (t = 0 s): it is the export's column "
                                    "of element 1 of signal x"),
], ids=["W-float", "e1-list", "f_hat-string", "node", "link-column", "element-column"])
def test_a_typed_or_reserved_signal_is_refused_at_the_first_step(tmp_path: Path, fmus: Path,
                                                                  signals: str, said: str) -> None:
    line = _refused("reference", _scenario(tmp_path / "s", signals), tmp_path / "ref")
    assert line.startswith("cosim reference: agent 1: protocol signals:Signals: ") and said in line


def test_under_cosim_run_too(tmp_path: Path, fmus: Path) -> None:
    line = _refused("run", _scenario(tmp_path / "s", '"W": 1.0'), tmp_path / "run")
    assert "signal W is 1.0 (type float) at step 0" in line and "a list of numbers" in line


def test_a_10_mib_string_signal_gives_a_short_line_and_a_small_summary(tmp_path: Path,
                                                                         fmus: Path) -> None:
    line = _refused("reference", _scenario(tmp_path / "s", '"big": "x" * (10 * 2**20)'),
                    tmp_path / "ref")
    assert "signal big is 'xxx" in line and len(line) < 400
    summary = tmp_path / "ref" / "summary.json"
    assert summary.stat().st_size < 100_000
    assert "signal big" in json.loads(summary.read_text())["error"]


def test_free_signals_of_any_name_and_shape_still_pass(tmp_path: Path, fmus: Path) -> None:
    """An int, a list of ints, a name with digits: none of them the trace's or the export's."""
    scenario = _scenario(tmp_path / "s", '"count": 3, "xs": [1, 2], "x_1": 0.5, "W": [0.1]')
    cosim("reference", str(scenario), "--duration", "0.02", "--out", str(tmp_path / "ref"))
