"""The ``sweep`` and ``tune`` commands behind :mod:`uw_manipulator.cli`: exit codes and messages.

Spec errors print one line naming the key and exit 2; a study that cannot start (its directory,
the scheduler) exits 1; Ctrl-C keeps what finished and exits 130.
"""

from __future__ import annotations

import sys
from pathlib import Path

from uw_manipulator.studies.spec import SpecError


def _error(command: str, text: str, code: int) -> int:
    print(f"uw-manipulator {command}: error: {text}", file=sys.stderr)
    return code


def _out_dir(args) -> Path:
    return Path(args.out) if args.out else Path(Path(args.spec).stem)


def sweep_command(args) -> int:
    from uw_manipulator.studies import engine, report, spec, sweep

    try:
        study = spec.load(args.spec, "sweep")
    except SpecError as exc:
        return _error("sweep", str(exc), 2)
    out = _out_dir(args)
    try:
        with engine.Cluster(args.workers, args.scheduler) as client:
            info = sweep.run_sweep(study, out, client, resume=args.resume)
    except KeyboardInterrupt:
        print(f"uw-manipulator sweep: interrupted; the runs that finished are in "
              f"{out / 'runs.parquet'} (continue with --resume)", file=sys.stderr)
        return 130
    except SpecError as exc:
        return _error("sweep", str(exc), 2)
    except (sweep.StudyError, ConnectionError, ValueError) as exc:
        return _error("sweep", str(exc), 1)
    index = report.sweep_report(out, study)
    print(f"sweep: {info['ran']} runs in {info['wall_s']:.1f} s "
          f"({info['ran'] / max(info['wall_s'], 1e-9):.1f} runs/s); {info['rows']} rows in "
          f"{out / 'runs.parquet'}; report {index}")
    return 0


def tune_command(args) -> int:
    from uw_manipulator.studies import engine, spec, sweep, tune

    try:
        study = spec.load(args.spec, "tune")
    except SpecError as exc:
        return _error("tune", str(exc), 2)
    out = _out_dir(args)
    try:
        with engine.Cluster(args.workers, args.scheduler) as client:
            result = tune.run_tune(study, out, client, trials=args.trials, storage=args.storage)
    except KeyboardInterrupt:
        print("uw-manipulator tune: interrupted; finished trials are in the study storage "
              "(rerun the same command to continue)", file=sys.stderr)
        return 130
    except (sweep.StudyError, ConnectionError, ValueError) as exc:
        return _error("tune", str(exc), 1)
    print(f"tune: {result['trials']} trials ({result['ran']} new in {result['wall_s']:.1f} s); "
          f"best cost {result['best_cost']:.6g} (default {result['default_cost']:.6g}); "
          f"{out / 'best.yaml'}; report {result['report']}")
    return 0
