"""Sweeps on real Dask clusters: the table, its determinism, resume after Ctrl-C, divergence,
a row reproduced by `simulate` with the params file the report gives, separate-process
`dask scheduler` and `dask worker`."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uw_manipulator import cli, schema
from uw_manipulator.metrics import summarize
from uw_manipulator.names import CONTROLLERS, PLANT
from uw_manipulator.simulator import SimResult
from uw_manipulator.studies import engine, report, spec as S, sweep, table

SPEC = """
base: [paper.yaml]
controllers: [fsmc, smc]
duration: 2.05
samples: 3
seed: 11
vary:
  plant.cd: {relative: 0.5}
  plant.current: {uniform: [[-0.2, -0.2], [0.2, 0.2]]}
  plant.disturbance: {uniform: [[1, 0.0, 1.0, 0.0], [1, 30.0, 5.0, 3.0]]}
  plant.m2: {grid: [1.5, 1.2]}
"""

# One worker runs the Dask tests (``--dist loadgroup``): one cluster, and the module's sweep
# fixture made once instead of once per worker and again whenever the order interleaves.
pytestmark = pytest.mark.xdist_group("dask")


def write_spec(tmp_path, text=SPEC, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return S.load(path, "sweep")


def same_table(a: Path, b: Path):
    """Equal to the bit, every column but the measured wall time."""
    ta, tb = table.read_columns(a), table.read_columns(b)
    assert list(ta) == list(tb)
    for name in ta:
        if name != "wall_s":
            assert np.array(ta[name]).tobytes() == np.array(tb[name]).tobytes(), name
    assert (a / "runs.csv").read_text().count("\n") == (b / "runs.csv").read_text().count("\n")


@pytest.fixture(scope="module")
def swept(dask_client, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    sp = write_spec(tmp)
    info = sweep.run_sweep(sp, tmp / "out", dask_client, log=lambda *a: None)
    return sp, tmp / "out", info


def test_table_has_every_run_and_the_contract_columns(swept):
    sp, out, info = swept
    assert info["rows"] == info["total"] == 2 * 3 * 2
    cols = table.read_columns(out)
    assert list(cols)[:9] == ["run_id", "sample", "controller", "plant.cd", "plant.current[0]",
                              "plant.current[1]", "plant.disturbance[0]",
                              "plant.disturbance[1]", "plant.disturbance[2]"]
    for name in ("rms_error_settled_1", "chatter_rms_2", "convergence_time_1", "wall_s",
                 "status"):
        assert name in cols
    assert cols["run_id"] == list(range(12)) and set(cols["status"]) == {"ok"}
    assert cols["controller"][:4] == ["fsmc", "smc", "fsmc", "smc"]
    # paired: both controllers of a sample saw the same values
    assert cols["plant.cd"][0] == cols["plant.cd"][1] != cols["plant.cd"][2]
    assert cols["plant.m2"] == [1.5] * 6 + [1.2] * 6
    assert (out / "spec.yaml").read_text() == sp.text
    csv_lines = (out / "runs.csv").read_text().splitlines()
    assert len(csv_lines) == 13 and csv_lines[0].split(",")[0] == "run_id"
    assert float(csv_lines[1].split(",")[3]) == cols["plant.cd"][0]      # repr: exact


@pytest.fixture(scope="module")
def reported(swept):
    sp, out, _ = swept
    return report.sweep_report(out, sp)


def test_report(swept, reported):
    sp, out, _ = swept
    index = reported
    rep = out / "report"
    for name in ("index.html", "summary.md", "summary.json", "distributions.png",
                 "within_tolerance.png", "sensitivity.png"):
        assert (rep / name).stat().st_size > 0, name
    assert "distributions.png" in index.read_text()
    md = (rep / "summary.md").read_text()
    assert "| fsmc | 6 | 0 |" in md and "plant.cd" in md
    assert len(list((rep / "worst").glob("run_*.yaml"))) == 6


def test_worst_run_params_file_reproduces_its_row(swept, reported, tmp_path):
    """`simulate --params` on the report's file gives the row's metrics to the bit."""
    sp, out, _ = swept
    rows = {r["run_id"]: r for r in table.read(out)}
    for path in sorted((out / "report" / "worst").glob("run_*.yaml"))[:2]:
        row = rows[int(path.stem.split("_")[1])]
        csv = tmp_path / f"{path.stem}.csv"
        assert cli.main(["simulate", "--controller", row["controller"], "--params", str(path),
                         "--out", str(csv)]) == 0
        m = summarize(SimResult.load(csv))
        # Its sections apply in a pushed namespace too (`run --namespace /arm1`).
        files = schema.load_yaml([path])
        for node in (PLANT, CONTROLLERS[row["controller"]]):
            assert schema.node_params(files, node, namespace="/arm1") == \
                schema.node_params(files, node), node
            assert any(key == f"/**/{node}" for key, _ in files), files.keys()
        for name in ("rms_error_settled", "max_error", "chatter_rms", "control_energy"):
            for j in (1, 2):
                assert np.float64(m[name][j - 1]).tobytes() == \
                    np.float64(row[f"{name}_{j}"]).tobytes(), (name, j)


def test_one_thread_worker_and_shuffled_order_give_the_same_table(swept, tmp_path):
    sp, out, _ = swept
    order = np.random.default_rng(5).permutation(12).tolist()
    with engine.Cluster(workers=1, processes=False) as client:
        sweep.run_sweep(sp, tmp_path / "one", client, order=order, log=lambda *a: None)
    same_table(out, tmp_path / "one")


def test_existing_study_needs_resume(swept):
    sp, out, _ = swept
    with pytest.raises(sweep.StudyError, match="--resume"):
        sweep.run_sweep(sp, out, None, log=lambda *a: None)


def test_diverging_sample_is_a_diverged_row(dask_client, tmp_path):
    sp = write_spec(tmp_path, "controllers: [smc, fsmc]\nduration: 0.5\nvary:\n"
                              "  plant.m1: {grid: [0.01]}\n  plant.m2: {grid: [0.01]}\n"
                              "  plant.rho: {grid: [1000.0, 0.0]}\n")
    sweep.run_sweep(sp, tmp_path / "out", dask_client, log=lambda *a: None)
    rows = table.read(tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok", "ok", "diverged", "diverged"]
    assert all(np.isnan(r["rms_error_1"]) and r["diverged_at"] < 0.01 for r in rows[2:])
    summary = report.summarize_table(table.read_columns(tmp_path / "out"), sp)
    assert summary["controllers"]["smc"]["diverged"] == 1
    assert summary["controllers"]["fsmc"]["within_tolerance"] == 0.0


# -- a cluster of separate processes: `dask scheduler` and `dask worker` ----------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def external_scheduler(tmp_path_factory):
    """`dask scheduler` and one `dask worker`, each in its own process group, ended by id."""
    tmp = tmp_path_factory.mktemp("dask")
    dask = str(Path(sys.executable).with_name("dask"))
    address = f"tcp://127.0.0.1:{_free_port()}"
    procs = []
    try:
        procs.append(subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
             "--no-dashboard", "--scheduler-file", str(tmp / "scheduler.json")],
            stdout=open(tmp / "scheduler.log", "w"), stderr=subprocess.STDOUT,
            start_new_session=True))
        _wait(lambda: (tmp / "scheduler.json").exists(), 60, "the scheduler")
        procs.append(subprocess.Popen(
            [dask, "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
            stdout=open(tmp / "worker.log", "w"), stderr=subprocess.STDOUT,
            start_new_session=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}))
        from distributed import Client
        with Client(address, timeout=60) as c:
            c.wait_for_workers(1, timeout=90)
        yield address
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)


def test_interrupted_then_resumed_on_separate_processes_gives_the_same_table(
        swept, external_scheduler, tmp_path, monkeypatch):
    """Ctrl-C during `sweep --scheduler` keeps the finished rows (exit 130); `--resume` runs
    only the rest; the table equals the one the two-worker LocalCluster made."""
    sp, ref, _ = swept
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(sp.text)
    out = tmp_path / "out"
    args = ["sweep", str(spec_path), "--out", str(out), "--scheduler", external_scheduler]
    old = sweep.CHECKPOINT_S
    sweep.CHECKPOINT_S = 0.0        # write the table after every batch
    # The sweep holds after its first partial table until the Ctrl-C has come: warm workers
    # once finished all 12 runs before the signal (exit 0, a fresh-clone CI run).
    interrupted = threading.Event()
    write = table.write

    def write_then_hold(path, rows, names):
        write(path, rows, names)
        if 0 < len(rows) < 12 and not interrupted.is_set():
            interrupted.wait(60)            # the KeyboardInterrupt is raised in here
    monkeypatch.setattr(table, "write", write_then_hold)

    def interrupt_at_first_rows():
        _wait(lambda: len(table.read(out)) > 0 if (out / "runs.parquet").exists() else False,
              120, "the first rows")
        os.kill(os.getpid(), signal.SIGINT)
        interrupted.set()
    watcher = threading.Thread(target=interrupt_at_first_rows, daemon=True)
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        watcher.start()
        assert cli.main(args) == 130
        kept = len(table.read(out))
        assert 0 < kept < 12
        assert cli.main([*args, "--resume"]) == 0
    finally:
        sweep.CHECKPOINT_S = old
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    same_table(ref, out)
