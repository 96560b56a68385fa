"""Study specs: every validation error path (one line naming the key, exit 2) and sampling."""

import numpy as np
import pytest

from conftest import REPO
from uw_manipulator import cli
from uw_manipulator.studies import sampling, spec as S

GOOD = """
base: [paper.yaml]
controllers: [fsmc, smc]
duration: 2.0
samples: 4
seed: 7
vary:
  plant.cd: {relative: 0.5}
  plant.current: {uniform: [[-0.2, -0.1], [0.2, 0.1]]}
  plant.rho: {normal: [1000.0, 10.0]}
  fsmc_controller.epsilon: {grid: [[800.0, 600.0], [1000.0, 750.0]]}
"""


def parse(text, kind="sweep", tmp=None):
    from pathlib import Path
    return S.parse(text, Path(tmp or ".") / "spec.yaml", kind)


def test_good_spec():
    sp = parse(GOOD)
    assert sp.controllers == ("fsmc", "smc") and sp.samples == 4 and sp.seed == 7
    assert [v.key for v in sp.vary] == ["plant.cd", "plant.current", "plant.rho",
                                        "fsmc_controller.epsilon"]
    cd = sp.vary[0]
    assert cd.kind == "uniform" and cd.args == (0.5, 1.5)


BAD = [
    ("vary: {arm.cd: {relative: 0.1}}", "vary.arm.cd: unknown node 'arm'"),
    ("vary: {plant.cdd: {relative: 0.1}}", "vary.plant.cdd: plant has no parameter 'cdd'"),
    ("vary: {plant.cd: {uniform: ['a', 2.0]}}", "vary.plant.cd: parameter 'cd' = 'a'"),
    ("vary: {plant.current: {uniform: [[0.0], [0.1]]}}",
     "vary.plant.current: parameter 'current' = [0.0]"),
    ("vary: {plant.current: {uniform: [0.0, 0.1]}}", "vary.plant.current: current is an array"),
    ("vary: {plant.cd: {uniform: [-1.0, 2.0]}}", "vary.plant.cd: parameter 'cd' = -1.0 is not "
                                                 "allowed: expected [0, 100]"),
    ("vary: {plant.m1: {grid: [1.0, 0.0]}}", "vary.plant.m1: parameter 'm1' = 0.0"),
    ("vary: {plant.cd: {uniform: [2.0, 1.0]}}", "vary.plant.cd: uniform bounds must be"),
    ("vary: {plant.cd: {normal: [1.0, -1.0]}}", "vary.plant.cd: normal standard deviation"),
    ("vary: {plant.cd: {between: [1.0, 2.0]}}", "vary.plant.cd: needs exactly one of"),
    ("vary: {plant.drag: {uniform: [0, 1]}}", "vary.plant.drag: uniform needs a real-valued"),
    ("vary: {plant.dt: {grid: [0.001]}}", "vary.plant.dt: the control period is shared"),
    ("vary: {plant.mode: {grid: [realtime]}}", "vary.plant.mode: not used by the offline"),
    ("vary: {ctpd_controller.kp: {grid: [[1.0, 1.0]]}}", "vary.ctpd_controller.kp: unknown node"),
    ("samples: -3", "samples: must be >= 0 (got -3)"),
    ("samples: 2.5", "samples: must be a whole number"),
    ("duration: 0", "duration: must be > 0"),
    ("controllers: [fsmc, pid]", "controllers: unknown controller 'pid'"),
    ("controllers: fsmc", "controllers: must be a non-empty list"),
    ("base: [nowhere.yaml]", "base: parameter file 'nowhere.yaml' not found"),
    ("colour: blue", "colour: not a sweep spec key"),
]


@pytest.mark.parametrize("line, message", BAD)
def test_every_error_names_its_key(line, message):
    doc = {"base": "base: [paper.yaml]", "controllers": "controllers: [fsmc]",
           "samples": "samples: 2", "duration": "duration: 1.0"}
    key = line.split(":")[0]
    doc[key] = line
    with pytest.raises(S.SpecError) as err:
        parse("\n".join(doc.values()))
    text = str(err.value)
    assert text.startswith(message) and "\n" not in text, text


def test_normal_draw_outside_the_range_is_a_spec_error():
    sp = parse("vary: {plant.rho: {normal: [1.0, 100.0]}}\nsamples: 50")
    with pytest.raises(S.SpecError, match=r"^vary.plant.rho: sample \d+ drew a value"):
        sampling.checked(sp, sampling.draw(sp.vary, sp.seed, sp.samples))


TUNE = """
controller: fsmc
vary: {plant.cd: {relative: 0.5}}
search:
  fsmc_controller.epsilon: {log_uniform: [[10.0, 10.0], [3000.0, 3000.0]]}
objective: {rms_error_settled: 1.0}
robust_over: {samples: 2}
trials: 3
"""
TUNE_BAD = [
    ("search:\n  fsmc_controller.epsilon: {log_uniform: [[0.0, 1.0], [2.0, 2.0]]}",
     "search.fsmc_controller.epsilon: log_uniform bounds must be > 0"),
    ("search:\n  plant.cd: {uniform: [0.5, 2.0]}", "search.plant.cd: unknown node 'plant'"),
    ("search:\n  fsmc_controller.epsilon: {normal: [1.0, 2.0]}",
     "search.fsmc_controller.epsilon: needs exactly one of uniform, log_uniform"),
    ("objective: {rms: 1.0}", "objective.rms: not a metric"),
    ("robust_over: {samples: 0}", "robust_over.samples: must be >= 1"),
    ("trials: 0", "trials: must be >= 1"),
    ("controller: lqr", "controller: unknown controller 'lqr'"),
    ("controllers: [fsmc]", "controllers: not a tune spec key (tune takes one `controller`)"),
]


@pytest.mark.parametrize("line, message", TUNE_BAD)
def test_tune_errors_name_their_key(line, message):
    blocks = {b.split(":")[0]: b for b in TUNE.strip().split("\n") if b and b[0] != " "}
    text = TUNE.strip()
    key = line.split(":")[0]
    if key in blocks:
        # replace that block (its line and the indented lines below it)
        lines, out, skip = text.split("\n"), [], False
        for ln in lines:
            if ln.startswith(key + ":"):
                out.append(line)
                skip = True
                continue
            if skip and ln.startswith(" "):
                continue
            skip = False
            out.append(ln)
        text = "\n".join(out)
    else:
        text += "\n" + line
    with pytest.raises(S.SpecError) as err:
        parse(text, "tune")
    assert str(err.value).startswith(message), str(err.value)


def test_cli_spec_error_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("vary: {plant.cd: {uniform: [-1.0, 2.0]}}\n")
    for command in ("sweep", "tune"):
        assert cli.main([command, str(bad), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"uw-manipulator {command}: error: ")
    assert not (tmp_path / "o").exists()


def test_draws_are_paired_and_independent_of_the_sample_count():
    sp = parse(GOOD)
    few = sampling.draw(sp.vary, 7, 3)
    many = sampling.draw(sp.vary, 7, 5)
    # grid point major: 2 epsilon grid points x draws; draw d is the same at every grid point
    assert [s.index for s in many] == list(range(10))
    for d in range(3):
        assert few[d].values == many[d].values
        same = {k: v for k, v in many[d].values.items() if k != "fsmc_controller.epsilon"}
        assert same == {k: v for k, v in many[5 + d].values.items()
                        if k != "fsmc_controller.epsilon"}
    assert many[0].values["fsmc_controller.epsilon"] == [800.0, 600.0]
    assert many[5].values["fsmc_controller.epsilon"] == [1000.0, 750.0]
    other = sampling.draw(sp.vary, 8, 3)
    assert other[0].values["plant.cd"] != few[0].values["plant.cd"]
    cds = np.array([s.values["plant.cd"] for s in sampling.draw(sp.vary, 7, 400)])
    assert cds.min() >= 0.5 and cds.max() <= 1.5 and 0.9 < cds.mean() < 1.1
    cur = np.array([s.values["plant.current"] for s in sampling.draw(sp.vary, 7, 400)])
    assert np.all(np.abs(cur) <= [0.2, 0.1]) and cur[:, 1].std() < cur[:, 0].std()
    assert many[0].overrides()["plant"].keys() == {"cd", "current", "rho"}


SHIPPED = REPO / "config" / "studies"


@pytest.mark.parametrize("name", sorted(p.name for p in SHIPPED.glob("*.yaml")))
def test_every_shipped_spec_is_valid_and_found_by_its_bare_name(name, tmp_path, monkeypatch):
    """The specs in config/studies/ (installed to share/uw_manipulator/config/studies/) load by
    bare name from any directory, as ``--params`` presets do, and pass validation."""
    monkeypatch.chdir(tmp_path)
    kind = "tune" if "search:" in (SHIPPED / name).read_text() else "sweep"
    sp = S.load(name, kind)
    assert sp.path.name == name and sp.path.is_file()
    assert sampling.checked(sp, sampling.draw(sp.vary, sp.seed, sp.samples))


def test_a_missing_spec_names_where_it_looked():
    with pytest.raises(S.SpecError, match=r"spec 'nosuch\.yaml' not found .*config/studies/"):
        S.load("nosuch.yaml", "sweep")
    # A path that is not there is not the shipped spec of the same name.
    with pytest.raises(S.SpecError, match=r"spec 'no/such/quick\.yaml' not found$"):
        S.load("no/such/quick.yaml", "sweep")
