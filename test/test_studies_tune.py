"""`tune` on a tiny search: it beats a bad start, and best.yaml loads in `simulate`."""

import pytest
import yaml

from uw_manipulator import cli, schema
from uw_manipulator.metrics import summarize
from uw_manipulator.simulator import SimResult
from uw_manipulator.studies import spec as S, tune

# With the sweep tests on one worker (``--dist loadgroup``): one Dask cluster for them all.
pytestmark = pytest.mark.xdist_group("dask")

SPEC = """
base: [paper.yaml, bad_gains.yaml]
controller: fsmc
duration: 2.2
seed: 3
vary:
  plant.cd: {relative: 0.3}
search:
  fsmc_controller.epsilon: {log_uniform: [[10.0, 10.0], [3000.0, 3000.0]]}
objective: {rms_error_settled: 1.0}
robust_over: {samples: 2}
trials: 6
"""
BAD = "fsmc_controller:\n  ros__parameters:\n    epsilon: [20.0, 15.0]\n"


def test_tune_beats_a_bad_start_and_best_yaml_runs(dask_client, tmp_path):
    (tmp_path / "bad_gains.yaml").write_text(BAD)
    (tmp_path / "tune.yaml").write_text(SPEC)
    sp = S.load(tmp_path / "tune.yaml", "tune")
    out = tmp_path / "out"
    res = tune.run_tune(sp, out, dask_client)
    assert res["trials"] == 6 and (out / "study.db").exists()
    # trial 0 is the start (the base files' gains); TPE finds a far better point in 5 more
    assert res["default_cost"] > 2 * res["best_cost"]
    best = yaml.safe_load((out / "best.yaml").read_text())
    eps = best["/**/fsmc_controller"]["ros__parameters"]["epsilon"]
    assert all(10.0 <= e <= 3000.0 for e in eps) and eps != [20.0, 15.0]
    # It applies to the controller in a pushed namespace too (`run --namespace /arm1`).
    files = schema.load_yaml([out / "best.yaml"])
    for ns in ("/", "/arm1"):
        assert schema.node_params(files, "fsmc_controller", namespace=ns)["epsilon"] == eps, ns
    assert (out / "report" / "history.png").exists() and (out / "trials.csv").exists()
    runs = {}
    for name, extra in (("default", []), ("tuned", ["--params", str(out / "best.yaml")])):
        csv = tmp_path / f"{name}.csv"
        assert cli.main(["simulate", "--controller", "fsmc", "--params", "paper.yaml",
                         "--params", str(tmp_path / "bad_gains.yaml"), *extra,
                         "--duration", "2.2", "--out", str(csv)]) == 0
        runs[name] = summarize(SimResult.load(csv))["rms_error_settled"]
    assert sum(runs["tuned"]) < sum(runs["default"]) / 2
    # A second call continues the same study (SQLite in DIR) up to --trials.
    more = tune.run_tune(sp, out, dask_client, trials=7)
    assert more["trials"] == 7 and more["ran"] == 1
