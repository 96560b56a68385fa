"""``uw-manipulator``: the project's command line (see ``uw-manipulator --help``)."""

from __future__ import annotations

import argparse
import sys
import time

EXECUTABLES = ("plant", "trajectory", "smc_controller", "fsmc_controller", "bsmc_controller",
               "ctpd_controller", "recorder", "player")


class CliError(Exception):
    """An error reported to the user as one line, exit code 1."""


def _params_files(names):
    from uw_manipulator.paths import config_file
    try:
        return [str(config_file(n)) for n in (names or ["paper.yaml"])]
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from None


def cmd_simulate(args) -> int:
    from uw_manipulator import config
    from uw_manipulator.metrics import summarize
    from uw_manipulator.simulator import simulate

    files = config.load_yaml(_params_files(args.params))
    plant_p = config.node_params(files, "plant")
    ctrl_p = config.node_params(files, config.CONTROLLER_NODES[args.controller])
    traj_p = config.node_params(files, "trajectory")
    duration = args.duration if args.duration is not None else plant_p["duration"]
    if not duration > 0:
        raise CliError("--duration must be > 0 s (the plant's duration 0 means 'forever', "
                       "which an offline run cannot do)")
    if ctrl_p["dt"] != plant_p["dt"]:
        raise CliError(f"controller dt {ctrl_p['dt']} differs from plant dt {plant_p['dt']}")
    plant = config.build_plant(plant_p)
    controller = config.build_controller(args.controller, ctrl_p)
    traj = config.build_trajectory(traj_p)
    t0 = time.perf_counter()
    res = simulate(plant, controller, traj, dt=plant_p["dt"], duration=duration,
                   substeps=plant_p["substeps"] or None, x0=config.initial_state(plant_p))
    wall = time.perf_counter() - t0
    m = summarize(res)
    print(f"{args.controller}: {len(res.t)} steps of {res.meta['dt'] * 1e3:g} ms in {wall:.3f} s; "
          f"RMS error after transient {m['rms_error_settled'][0]:.4g} / "
          f"{m['rms_error_settled'][1]:.4g} rad; peak |tau| {m['peak_torque'][0]:.4g} / "
          f"{m['peak_torque'][1]:.4g} N·m; torque above 20 Hz (RMS) "
          f"{m['chatter_rms'][0]:.4g} / {m['chatter_rms'][1]:.4g} N·m")
    if args.out:
        res.save(args.out)
        print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="uw-manipulator", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("simulate", help="closed loop offline, without ROS (same core code)")
    sp.add_argument("--controller", required=True, choices=("smc", "fsmc", "bsmc", "ctpd"))
    sp.add_argument("--params", action="append", metavar="FILE",
                    help="ROS parameter YAML, repeatable, later files override (default: "
                         "the installed config/paper.yaml)")
    sp.add_argument("--duration", type=float, help="simulated time, s (default: plant duration)")
    sp.add_argument("--out", metavar="FILE", help="write the run as .csv or .npz")
    sp.set_defaults(func=cmd_simulate)
    return ap


def main(argv=None) -> int:
    from uw_manipulator.config import ParameterError

    ap = build_parser()
    args, rest = ap.parse_known_args(argv)
    if rest and args.command not in ("node",):
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    try:
        return args.func(args)
    except (CliError, ParameterError, ValueError, FileNotFoundError) as exc:
        print(f"uw-manipulator {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"uw-manipulator {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
