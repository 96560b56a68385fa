"""`uw-manipulator simulate` from the command line."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import REPO
from graphutil import CLI, graph_env, next_domain
from uw_manipulator.cli import main as cli_main
from uw_manipulator.simulator import SimResult

PAPER = str(REPO / "config" / "paper.yaml")


def cli(*args, **kw):
    return subprocess.run([*CLI, *args],
                          capture_output=True, text=True, timeout=300, **kw)


def test_simulate_writes_csv_and_npz(tmp_path):
    for ext in ("csv", "npz"):
        out = tmp_path / f"run.{ext}"
        r = cli("simulate", "--controller", "fsmc", "--params", PAPER, "--duration", "2",
                "--out", str(out))
        assert r.returncode == 0, r.stderr
        res = SimResult.load(out)
        assert len(res.t) == 2000 and res.t[-1] == 1.999
        assert np.abs(res.error[-1]).max() < 0.2
    assert "fsmc: 2000 steps" in r.stdout


def test_simulate_error_is_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant:\n  ros__parameters:\n    dt: -1.0\n")
    r = cli("simulate", "--controller", "smc", "--params", PAPER, "--params", str(bad))
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and "'dt'" in r.stderr


def test_a_replay_error_is_the_commands_one_line(tmp_path):
    """Named as every command's errors are, not as the player node inside it."""
    r = cli("replay", str(tmp_path), env=graph_env(next_domain()))   # it joins a domain
    assert r.returncode == 1
    assert r.stderr == f"uw-manipulator replay: error: {tmp_path} holds no .mcap file\n", \
        r.stderr


def test_simulate_checks_its_output_file_before_it_runs(tmp_path, capsys):
    code = cli_main(["simulate", "--controller", "smc", "--params", PAPER,
                     "--out", str(tmp_path / "x.txt")])
    out, err = capsys.readouterr()
    assert code == 1
    assert err == ("uw-manipulator simulate: error: output file must end in .csv or .npz "
                   f"(got '{tmp_path / 'x.txt'}')\n"), err
    assert "steps" not in out, out        # nothing ran


def test_simulate_shorter_than_the_transient_says_so_instead_of_nan(capsys):
    assert cli_main(["simulate", "--controller", "smc", "--params", PAPER,
                     "--duration", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "RMS error after transient n/a (the run ends before t = 2 s)" in out, out
    assert "nan" not in out, out


@pytest.mark.parametrize("command,message", [
    (["run", "--controller", "smc", "--no-bag", "--duration", "-1"],
     "uw-manipulator run: error: parameter 'duration' = -1.0 is not allowed: expected [0, "),
    (["paper", "--duration", "0"], "uw-manipulator paper: error: --duration must be > 0 s"),
])
def test_a_bad_duration_is_refused_before_a_graph_starts(tmp_path, capsys, command, message):
    code = cli_main([*command, "--out" if command[0] == "paper" else "--log-dir",
                     str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert code == 1 and err.startswith(message), err
    assert not (tmp_path / "out").exists() and out == "", out


def test_run_checks_every_nodes_parameters_before_a_graph_starts(tmp_path, capsys):
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**/fsmc_controller:\n  ros__parameters:\n    epsilom: [1.0, 2.0]\n")
    code = cli_main(["run", "--controller", "fsmc", "--no-bag", "--params", PAPER, "--params",
                     str(typo), "--log-dir", str(tmp_path / "logs")])
    err = capsys.readouterr().err
    assert code == 1 and err == (
        "uw-manipulator run: error: parameter 'epsilom' is not a parameter of fsmc_controller "
        "(section '/**/fsmc_controller'); did you mean 'epsilon'?\n"), err
    assert not (tmp_path / "logs").exists()


def test_a_params_file_that_is_a_directory_is_one_line(tmp_path, capsys):
    assert cli_main(["simulate", "--controller", "smc", "--params", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Is a directory" in err, err


@pytest.mark.parametrize("args", [["report", "no-such-bag", "--workers"],
                                  ["paper", "--jobs"], ["sweep", "quick", "--workers"],
                                  ["tune", "quick", "--trials"]])
def test_counts_below_one_are_usage_errors_before_anything_is_read(args):
    """A usage error (exit 2, one line), as argparse gives for a count that is no integer."""
    r = cli(*args, "0")
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr == (f"uw-manipulator {args[0]}: error: argument {args[-1]}: must be >= 1 "
                        f"(got 0) (see uw-manipulator {args[0]} --help)\n"), r.stderr


def test_help():
    r = cli("--help")
    assert r.returncode == 0 and "simulate" in r.stdout


def test_paper_command_runs_studies_through_the_graph(graph, tmp_path):
    """The main job, shortened: two of its runs through the graph, recorded, then the report."""
    from graphutil import next_domains

    out = tmp_path / "paper"
    r = graph.cli("paper", "--out", str(out), "--duration", "0.3", "--only", "s41_no_water",
                  "s42_fsmc_1ms", "--no-animation", "--jobs", "2",
                  "--domain-id", str(next_domains(2)))
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "bags" / "s41_no_water" / "metadata.yaml").exists()
    assert (out / "bags" / "s42_fsmc_1ms" / "s42_fsmc_1ms_0.mcap").exists()
    md = (out / "report" / "metrics.md").read_text()
    assert "Section 4.1" in md and "Section 4.2: SMC vs FSMC, T_s = 1 ms" in md
    assert "[2/2] s42_fsmc_1ms" in r.stdout
    again = graph.cli("paper", "--out", str(out), "--duration", "0.3", "--only", "s41_no_water",
                      "--jobs", "1")
    assert again.returncode == 1 and "--force" in again.stderr
    # One run redone: the report still covers the other bag (it had shown the redone alone).
    redo = graph.cli("paper", "--out", str(out), "--duration", "0.3", "--only", "s41_no_water",
                     "--no-animation", "--jobs", "1", "--force",
                     "--domain-id", str(graph.domain))
    assert redo.returncode == 0, redo.stdout + redo.stderr
    assert "report over 1 new and 1 kept from before" in redo.stdout, redo.stdout
    md = (out / "report" / "metrics.md").read_text()
    assert "Section 4.1" in md and "Section 4.2: SMC vs FSMC, T_s = 1 ms" in md, md


def test_paper_only_matching_nothing_is_an_error(tmp_path):
    """A misspelt --only had run nothing and written an empty report, exit 0."""
    r = cli("paper", "--out", str(tmp_path / "p"), "--only", "s43")
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stderr.startswith("uw-manipulator paper: error: --only s43 matches none of the "
                               "paper's runs: s41_no_water, "), r.stderr
    assert not (tmp_path / "p").exists()


def test_a_run_commands_heap_is_frozen_once_its_watcher_is_up():
    """What `run`/`paper` made before the graph steps (imports, the watcher's rclpy) is frozen:
    the full collection as a run ends does not walk it.  In a fresh interpreter (the freeze is
    for the whole process)."""
    code = ("import gc, sys\n"
            "from uw_manipulator import cli\n"
            "from uw_manipulator.nodes import monitor\n"
            "monitor.RunMonitor = lambda *a: object()\n"
            "before = gc.get_freeze_count()\n"
            "cli.Progress('run', 1.0, tty=False).monitor(0)(None)\n"
            "print(before, gc.get_freeze_count(), len(gc.get_objects()))\n")
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    before, frozen, tracked = map(int, out.stdout.split())
    assert before == 0 and frozen > 10000 and tracked < 1000, out.stdout


def test_the_command_takes_the_signals_before_it_parses_its_arguments():
    """Started as a background job (SIGINT inherited ignored), a Ctrl-C during the argument
    parsing ends the command with 130 instead of being dropped; SIGTERM likewise."""
    code = ("import os, signal, sys\n"
            "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "from uw_manipulator import cli\n"
            "build = cli.build_parser\n"
            "def parser():\n"
            "    os.kill(os.getpid(), int(sys.argv[1]))   # arrives while parsing\n"
            "    return build()\n"
            "cli.build_parser = parser\n"
            "sys.exit(cli.main(['run', '--controller', 'smc', '--no-bag']))\n")
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = subprocess.run([sys.executable, "-P", "-c", code, str(int(sig))],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 130, (sig, out.returncode, out.stderr)
        assert "interrupted" in out.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_during_the_commands_own_imports_is_exit_130_without_a_traceback(sig,
                                                                               tmp_path):
    """The script's module imports argparse and more before main() takes the signals: a
    Ctrl-C there (a soak's SIGINT 0.04 s after the start) ended the interpreter with a
    KeyboardInterrupt traceback and exit -2.  Nothing has started then: exit 130, quietly."""
    script = tmp_path / "uw-manipulator"      # as the console script is named
    script.write_text("import builtins, os, signal, sys\n"
                      "real = builtins.__import__\n"
                      "def hooked(name, *a, **k):\n"
                      "    if name == 'argparse':   # during cli's imports\n"
                      "        os.kill(os.getpid(), int(os.environ['SIG']))\n"
                      "    return real(name, *a, **k)\n"
                      "builtins.__import__ = hooked\n"
                      "import uw_manipulator.cli\n"
                      "print('imported')\n")
    out = subprocess.run([sys.executable, "-P", str(script), "run", "--controller", "smc"],
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "SIG": str(int(sig))})
    assert out.returncode == 130, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr and "imported" not in out.stdout, out.stderr


SPAWNING_SCRIPT = """import signal, sys
from uw_manipulator import cli
early = signal.getsignal(signal.SIGINT) is cli._stopped_early


def in_worker():
    return repr(signal.getsignal(signal.SIGINT)), repr(signal.getsignal(signal.SIGTERM))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # as the studies' engine does
    import multiprocessing
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        print("|".join([str(early), *pool.apply(in_worker)]))
"""


def test_the_early_stop_handler_is_the_scripts_not_its_spawned_workers(tmp_path):
    """The console script takes the stop signals first thing; a worker multiprocessing spawns
    from it (Dask's, for sweep and tune) copies its argv and runs the script again as
    ``__mp_main__``: it must keep the SIGINT it inherited ignored, not end itself at once."""
    script = tmp_path / "uw-manipulator"
    script.write_text(SPAWNING_SCRIPT)
    out = subprocess.run([sys.executable, "-P", str(script)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    early, sigint, sigterm = out.stdout.strip().split("|")
    assert early == "True"                              # the script itself has it
    assert sigint == "<Handlers.SIG_IGN: 1>" and "_stopped_early" not in sigterm, out.stdout


@pytest.mark.parametrize("with_rclpy", [True, False])
def test_the_script_keeps_exit_code_and_output_and_skips_the_teardown_after_rclpy(with_rclpy):
    """``entry`` (the console script): the command's exit code and every byte it printed
    (a pipe: block-buffered) survive; a process that loaded rclpy skips the interpreter's
    teardown (an atexit handler stands for it), any other exits as usual."""
    code = ("import atexit, sys\n"
            + ("import rclpy\n" if with_rclpy else "")
            + "from uw_manipulator import cli\n"
            "atexit.register(lambda: print(' teardown', end=''))\n"
            "cli.main = lambda: (print('last line', end=''), 3)[1]\n"
            "cli.entry()\n")
    r = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 3, r.stderr
    assert r.stdout == ("last line" if with_rclpy else "last line teardown"), r.stdout


@pytest.mark.parametrize("argv", [["run", "--controller", "pid"], ["frobnicate"], ["simulate"]])
def test_a_usage_error_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1, err
    assert err.startswith("uw-manipulator") and ": error: " in err and "--help)" in err, err


def test_an_error_that_a_stop_signal_caused_is_the_interruption(monkeypatch, capsys):
    """A KeyboardInterrupt raised while a C extension initialises comes out of the import as
    ImportError ("initialization failed": rclpy's pybind11 module, when a soak's SIGINT
    reached `run` as its progress monitor imported rclpy): exit 130 and one line, not a
    traceback and exit 1.  The same error without a stop signal is still a traceback."""
    from uw_manipulator import cli as cli_mod

    def loading_an_extension(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)                               # the handler raises before this ends
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc      # as pybind11 does
        raise AssertionError("no stop signal came")

    def failing(args):
        raise ImportError("initialization failed")

    def failing_after_a_stop(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            pass                                    # handled; then a failure of its own
        raise RuntimeError("a clean-up that fails")

    monkeypatch.setenv("UW_MANIPULATOR_SERVER", "")     # simulate is served by a warm server
    monkeypatch.setattr(cli_mod, "cmd_simulate", loading_an_extension)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert cli_mod.main(["simulate", "--controller", "smc"]) == 130
        assert capsys.readouterr().err == "uw-manipulator simulate: interrupted\n"
        # The next call (in this process) is not the last one's interruption.
        monkeypatch.setattr(cli_mod, "cmd_simulate", failing)
        with pytest.raises(ImportError, match="initialization failed"):
            cli_mod.main(["simulate", "--controller", "smc"])
        # An error of its own after a stop signal is still a traceback, not "interrupted".
        monkeypatch.setattr(cli_mod, "cmd_simulate", failing_after_a_stop)
        with pytest.raises(RuntimeError, match="a clean-up that fails"):
            cli_mod.main(["simulate", "--controller", "smc"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
