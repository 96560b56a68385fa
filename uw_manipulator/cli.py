"""uw-manipulator: simulate, run, record, replay and report the two-link underwater manipulator
(SMC and FSMC, Huang & Wang 2023) through ROS 2 graphs or offline; `uw-manipulator COMMAND --help`
for each command."""

import _signal
import os
import sys


def _stopped_early(signum, frame):
    """A stop signal before :func:`main` has its handlers: nothing has started yet."""
    os._exit(0 if sys.argv[1:2] == ["node"] else 130)


if __name__ == "__main__" or os.path.basename(
        getattr(sys.modules.get("__main__"), "__file__", None) or "") == "uw-manipulator":
    # Run as the program (``python -m`` or the console script): a Ctrl-C during the imports
    # below ended the interpreter with a KeyboardInterrupt traceback (exit -2).  First thing,
    # through the built-in ``_signal`` (``signal`` itself takes milliseconds to import; and
    # no ``from __future__``, which imports a module too).  Keyed on the main script, not on
    # argv: a worker that multiprocessing spawns (Dask's, for sweep and tune) copies argv and
    # re-runs the script as ``__mp_main__``, and must keep the SIGINT it inherited ignored.
    _signal.signal(_signal.SIGINT, _stopped_early)
    _signal.signal(_signal.SIGTERM, _stopped_early)

import argparse  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402

from uw_manipulator.domainclaim import MAX_DOMAIN_ID  # noqa: E402
from uw_manipulator.names import CONTROLLERS, EXECUTABLES  # noqa: E402


def _from_an_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was raised from a KeyboardInterrupt (its cause or context, at any
    depth), that is from a stop signal: raised while a C extension initialises, the
    interrupt comes out as the extension's ImportError ("initialization failed": pybind11
    raises it from the error the init raised; rclpy's, in the progress monitor)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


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
    from uw_manipulator.metrics import SETTLE_TIME, summarize
    from uw_manipulator.simulator import SimResult, simulate_compiled

    if args.out:
        SimResult.check_path(args.out)          # before the run, not after it
    files = config.load_yaml(_params_files(args.params))
    plant_p = config.node_params(files, "plant")
    ctrl_p = config.node_params(files, CONTROLLERS[args.controller])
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
    res = simulate_compiled(plant, controller, traj, dt=plant_p["dt"], duration=duration,
                            substeps=plant_p["substeps"] or None, x0=config.initial_state(plant_p))
    wall = time.perf_counter() - t0
    m = summarize(res)
    settled = m["rms_error_settled"]
    settled = (f"{settled[0]:.4g} / {settled[1]:.4g} rad" if res.t[-1] >= SETTLE_TIME
               else f"n/a (the run ends before t = {SETTLE_TIME:g} s)")
    print(f"{args.controller}: {len(res.t)} steps of {res.meta['dt'] * 1e3:g} ms in {wall:.3f} s; "
          f"RMS error after transient {settled}; peak |tau| {m['peak_torque'][0]:.4g} / "
          f"{m['peak_torque'][1]:.4g} N·m; torque above 20 Hz (RMS) "
          f"{m['chatter_rms'][0]:.4g} / {m['chatter_rms'][1]:.4g} N·m")
    if args.out:
        res.save(args.out)
        print(f"wrote {args.out}")
    return 0


def cmd_sweep(args) -> int:
    from uw_manipulator.studies.commands import sweep_command
    return sweep_command(args)


def cmd_tune(args) -> int:
    from uw_manipulator.studies.commands import tune_command
    return tune_command(args)


def cmd_node(args) -> int:
    # Through the same entry point as `ros2 run` (lib/uw_manipulator/<exe>), so that a stop
    # signal during the node's start-up imports is a clean exit 0 here too.
    from uw_manipulator.nodes import _boot

    if args.exe not in EXECUTABLES:
        raise CliError(f"unknown executable {args.exe!r}; expected one of {', '.join(EXECUTABLES)}")
    return _boot.run(args.exe, args.rest)


class Progress:
    """One status line ``label: sim t / T s`` from the plant's ``~/stats`` (plain lines when
    stdout is not a terminal); keeps the latest statistics for the summary."""

    def __init__(self, label: str, total: float | None, tty: bool | None = None):
        self.label, self.total, self.last = label, total, -1.0
        self.tty = sys.stdout.isatty() if tty is None else tty
        self.stats: dict[str, str] = {}

    def on_stats(self, values: dict[str, str]):
        self.stats = values
        try:
            t = float(values["sim_time_s"])
        except (KeyError, ValueError):
            return
        if t - self.last < 0.999 and t != self.total:
            return
        self.last = t
        total = f" / {self.total:g}" if self.total else ""
        text = f"{self.label}: sim {t:.1f}{total} s"
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", flush=True)

    def monitor(self, domain_id, namespace: str = "/"):
        """The launcher's ``monitor`` factory: follow the graph's plant/stats."""
        def make(graph):
            import gc

            from uw_manipulator.stopsignals import signals_held
            # Held: a stop signal raised inside rclpy's C extension as it loads would come
            # out as an ImportError; it is delivered as the import ends (KeyboardInterrupt).
            with signals_held():
                from uw_manipulator.nodes.monitor import RunMonitor
            watcher = RunMonitor(self.on_stats, domain_id, namespace)
            if not gc.get_freeze_count():
                # The imports and the watcher's rclpy live as long as this command: frozen
                # (once: later runs' objects must stay collectable), the full collection as
                # a run ends (35 ms) does not walk them.
                gc.collect()
                gc.freeze()
            return watcher
        return make

    def summary(self) -> str:
        st = self.stats
        if "steps" not in st:
            return ""
        return f"{st['steps']} steps, real-time factor {st.get('real_time_factor', '?')}; "

    def done(self, text: str):
        print(("\r" if self.tty else "") + f"{self.label}: {text}", flush=True)


def cmd_run(args) -> int:
    from uw_manipulator import domainclaim, graphspec, schema

    files = _params_files(args.params)
    sections = schema.load_yaml(files)
    # Every node's parameters (and --duration) checked as the nodes will check them, before
    # anything starts: one line instead of a failed graph.
    given = {} if args.duration is None else {"plant": {"duration": args.duration}}
    checked = {node: schema.node_params(sections, node, given.get(node))
               for node, _ in graphspec.graph_nodes(args.controller, record=not args.no_bag)}
    plant_p = checked["plant"]
    if args.no_bag and args.bag:
        raise CliError("--bag and --no-bag exclude each other")
    # The domain is ours before anything is created (a refused run leaves no bag behind), and
    # given to the nodes as the number claimed, not as the text rcl would read again.
    domain = domainclaim.current_domain(args.domain_id)
    with domainclaim.claimed([domain], f"uw-manipulator run --controller {args.controller}"):
        return _run_claimed(args, files, plant_p, domain)


def _run_claimed(args, files, plant_p, domain: int) -> int:
    import shutil
    import tempfile
    from pathlib import Path

    from uw_manipulator.launcher import run_graph

    duration = plant_p["duration"]
    bag = None
    if not args.no_bag:
        bag = Path(args.bag or Path("runs") / time.strftime(f"{args.controller}_%Y%m%d_%H%M%S"))
        if bag.exists():
            raise CliError(f"bag {bag} exists already; choose a new --bag directory")
        bag.parent.mkdir(parents=True, exist_ok=True)
    scratch = not args.log_dir and bag is None     # logs only worth keeping if it fails
    run_dir = Path(args.log_dir or (bag.parent / (bag.name + ".logs") if bag is not None
                                    else tempfile.mkdtemp(prefix="uw-run-")))
    prog = Progress(f"{args.controller} {args.mode or plant_p['mode']}", duration or None)
    ns = "/" + args.namespace.strip("/")
    out = run_graph(args.controller, files, run_dir, mode=args.mode, duration=args.duration,
                    bag=bag, domain_id=domain, namespace=ns,
                    monitor=prog.monitor(domain, ns), stats_readers=1)
    kept = f"; bag {bag}" if bag else ""
    if out.code == 0 and scratch:
        shutil.rmtree(run_dir, ignore_errors=True)
    else:
        kept += f"; logs in {run_dir}"
    if out.code == 0:
        prog.done(f"finished: {prog.summary()}{out.wall:.1f} s wall{kept}")
    elif out.code == 130:
        prog.done(f"interrupted after {out.wall:.1f} s wall{kept}")
    else:
        prog.done(f"failed{kept}")
        print(f"uw-manipulator run: error: {out.message}", file=sys.stderr)
    return out.code


def cmd_replay(args) -> int:
    from uw_manipulator.nodes import player
    from uw_manipulator.nodes._common import run_node

    ros = ["player", "--ros-args", "-p", f"bag:={args.bag}", "-p", f"rate:={args.rate}",
           "-p", f"loop:={'true' if args.loop else 'false'}", "-p", f"start:={args.start}",
           "-p", f"wait_for_subscribers:={args.wait_for_subscribers}"]
    if args.topics:
        ros += ["-p", "topics:=[" + ",".join(f"'{t}'" for t in args.topics) + "]"]
    # The player in this process: a stop signal ends it cleanly, and the command says 130.
    code = run_node(player.PlayerNode, args=ros, signal_code=130,
                    error_prefix="uw-manipulator replay: ")
    if code == 130:
        print("uw-manipulator replay: interrupted", file=sys.stderr)
    return code


def cmd_bag_repair(args) -> int:
    from uw_manipulator.bag import has_summary, repair

    for bag in args.bags:
        complete = has_summary(bag)
        counts = repair(bag)
        total = sum(counts.values())
        print(f"{bag}: {'rewrote' if complete else 'repaired'} — {total} messages on "
              f"{len(counts)} topics ({', '.join(f'{t}: {c}' for t, c in counts.items())})")
    return 0


def cmd_report(args) -> int:
    from pathlib import Path

    from uw_manipulator.report import load_bags, make_report, prepare_workers

    prepare_workers(args.workers)       # its imports overlap the reading of the bags
    runs = load_bags(args.bags)
    out = Path(args.out)
    make_report(runs, out, animate=not args.no_animation, workers=args.workers)
    print(f"report: {out / 'index.html'}, {out / 'metrics.md'}, {out / 'metrics.json'}")
    return 0


#: The paper's studies: (bag name, controller, parameter files after paper.yaml).
PAPER_RUNS = [
    ("s41_no_water", "ctpd", ["section41.yaml", "plant_no_water.yaml"]),
    ("s41_drag_added_mass", "ctpd", ["section41.yaml", "plant_drag_added_mass.yaml"]),
    ("s41_buoyancy", "ctpd", ["section41.yaml", "plant_buoyancy.yaml"]),
    ("s41_all_water", "ctpd", ["section41.yaml", "plant_all_water.yaml"]),
    ("s42_smc_1ms", "smc", []),
    ("s42_fsmc_1ms", "fsmc", []),
    ("s42_smc_0.1ms", "smc", ["fast.yaml"]),
    ("s42_fsmc_0.1ms", "fsmc", ["fast.yaml"]),
]


def cmd_paper(args) -> int:
    from pathlib import Path

    from uw_manipulator import domainclaim

    if args.duration is not None and not args.duration > 0:
        raise CliError("--duration must be > 0 s (it shortens every run; each run's own "
                       "duration comes from the paper's files)")
    out = Path(args.out)
    bags_dir, logs_dir = out / "bags", out / "logs"
    runs = [r for r in PAPER_RUNS if not args.only or any(o in r[0] for o in args.only)]
    if not runs:
        raise CliError(f"--only {' '.join(args.only)} matches none of the paper's runs: "
                       f"{', '.join(n for n, _, _ in PAPER_RUNS)}")
    existing = [n for n, _, _ in runs if (bags_dir / n).exists()]
    if existing and not args.force:
        raise CliError(f"{bags_dir} already holds {', '.join(existing)}; use a new --out or "
                       "--force to replace them")
    jobs = max(1, min(args.jobs or 1, len(runs)))
    base = domainclaim.current_domain(args.domain_id)
    if base + jobs - 1 > MAX_DOMAIN_ID:
        raise CliError(f"--jobs {jobs} from ROS domain {base} needs domains up to "
                       f"{base + jobs - 1}; the highest is {MAX_DOMAIN_ID}")
    t0 = time.monotonic()
    # Every lane's domain is ours before the old bags go (a refused paper run deletes nothing),
    # and only while graphs run: not through the report.
    with domainclaim.claimed(range(base, base + jobs), f"uw-manipulator paper --out {out}"):
        code = _paper_runs(args, runs, jobs, base, bags_dir, logs_dir, t0)
    if code:
        return code
    from uw_manipulator.report import load_bags, make_report, prepare_workers

    prepare_workers()                   # its imports overlap the reading of the bags
    # Over every bag of the paper in DIR, not only those run now: `--only X --force` redoes X,
    # and the report had then shown X alone (the other sections' old figures left beside it).
    names_now = {n for n, _, _ in runs}
    shown = [n for n, _, _ in PAPER_RUNS
             if n in names_now or (bags_dir / n / "metadata.yaml").exists()]
    make_report(load_bags([bags_dir / n for n in shown]), out / "report",
                animate=not args.no_animation)
    kept = f" and {len(shown) - len(runs)} kept from before" if len(shown) > len(runs) else ""
    print(f"paper: {len(runs)} runs in {time.monotonic() - t0:.0f} s; bags in {bags_dir}; "
          f"report over {len(runs)} new{kept}: {out / 'report' / 'index.html'}")
    return 0


def _paper_runs(args, runs, jobs, base, bags_dir, logs_dir, t0) -> int:
    """Every run of ``runs`` through its graph, ``jobs`` at once; 0, or 130 if interrupted
    (CliError if one failed)."""
    import shutil
    import threading
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from uw_manipulator.launcher import run_graph

    for name, _, _ in runs:
        for d in (bags_dir / name, logs_dir / name):
            if d.exists():
                shutil.rmtree(d)
    bags_dir.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    lanes = list(range(base, base + jobs))          # one ROS domain per graph running at once
    lock = threading.Lock()

    def one(i, name, kind, extra):
        with lock:
            domain = lanes.pop(0)
        try:
            prog = Progress(f"[{i}/{len(runs)}] {name}", args.duration or 10.0,
                            tty=None if jobs == 1 else False)
            res = run_graph(kind, _params_files(["paper.yaml", *extra]), logs_dir / name,
                            duration=args.duration, bag=bags_dir / name, domain_id=domain,
                            monitor=prog.monitor(domain), stop=stop, stats_readers=1)
            if res.code == 0:
                prog.done(f"done in {res.wall:.1f} s wall (total {time.monotonic() - t0:.0f} s)")
            else:
                prog.done("interrupted" if res.code == 130 else "failed")
            return name, res
        finally:
            with lock:
                lanes.append(domain)

    # The longest runs first, so that the lanes end together.
    order = sorted(enumerate(runs, 1), key=lambda r: "fast.yaml" not in r[1][2])
    failed = None
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        pending = {pool.submit(one, i, *r) for i, r in order}
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    name, res = fut.result()
                    if res.code != 0 and failed is None:
                        failed = (name, res)
                        stop.set()
        except KeyboardInterrupt:
            stop.set()
            wait(pending)
            return 130
    if failed is not None:
        name, res = failed
        if res.code == 130:
            return 130
        raise CliError(f"run {name} failed: {res.message}")
    return 0


#: Commands a warm server runs in a process of its own (pure computation, no ROS graph).
SERVED = ("simulate",)


def cmd_serve(args) -> int:
    """A warm server for the graphs of later commands, until Ctrl-C or SIGTERM."""
    from uw_manipulator.paths import default_server_socket
    # What a graph's own zygote gets from the launcher's environment: no BLAS threads.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from uw_manipulator.nodes import _server
    return _server.serve(args.socket or default_server_socket())


def cmd_shm_clean(args) -> int:
    """Remove Fast DDS shared-memory segments that killed processes left behind."""
    from uw_manipulator import shm
    n, size = shm.remove_abandoned(min_age=args.min_age, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {n} files ({size / 2**20:.1f} MiB) of abandoned Fast DDS segments in "
          f"{shm.SHM_DIR}")
    return 0


def _int_in(lo: int, hi: int | None = None):
    """An argparse type: an integer in ``lo`` .. ``hi`` (no upper bound: ``None``); else a
    usage error saying the bounds."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
        if n < lo or (hi is not None and n > hi):
            bounds = f">= {lo}" if hi is None else f"in {lo} .. {hi}"
            raise argparse.ArgumentTypeError(f"must be {bounds} (got {n})")
        return n
    return parse


#: Workers, jobs, trials; a ROS domain id Fast DDS can use.
_count = _int_in(1)
_domain = _int_in(0, MAX_DOMAIN_ID)


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line (INTERFACES.md: errors print one clear line), exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="uw-manipulator", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND",
                            parser_class=_Parser)

    sp = sub.add_parser("simulate", help="closed loop offline, without ROS (same core code)")
    sp.add_argument("--controller", required=True, choices=tuple(CONTROLLERS))
    sp.add_argument("--params", action="append", metavar="FILE",
                    help="ROS parameter YAML, repeatable, later files override (default: "
                         "the installed config/paper.yaml)")
    sp.add_argument("--duration", type=float, help="simulated time, s (default: plant duration)")
    sp.add_argument("--out", metavar="FILE", help="write the run as .csv or .npz")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("node", help="run one node exactly as `ros2 run uw_manipulator EXE`",
                        description="Run one node; arguments after EXE (--ros-args ...) are "
                                    "passed to it. Executables: " + ", ".join(EXECUTABLES))
    sp.add_argument("exe", metavar="EXE")
    sp.set_defaults(func=cmd_node)

    sp = sub.add_parser("run", help="start plant, trajectory, controller (and recorder) as "
                                    "processes and wait for the end")
    sp.add_argument("--controller", required=True, choices=tuple(CONTROLLERS))
    sp.add_argument("--params", action="append", metavar="FILE",
                    help="ROS parameter YAML for every node, repeatable (default: paper.yaml)")
    sp.add_argument("--bag", metavar="DIR", help="the new bag directory every topic is recorded "
                                                 "to (default: runs/<controller>_<date>_<time>)")
    sp.add_argument("--no-bag", action="store_true", help="do not start the recorder")
    sp.add_argument("--mode", choices=("lockstep", "realtime"), help="plant mode (default: "
                                                                     "from the parameters)")
    sp.add_argument("--duration", type=float, help="simulated time, s (default: parameters)")
    sp.add_argument("--domain-id", type=_domain, help="ROS_DOMAIN_ID for the graph (default: "
                                                  "inherited)")
    sp.add_argument("--log-dir", metavar="DIR", help="where node logs go (default: beside the "
                                                     "bag, or a temporary directory)")
    sp.add_argument("--namespace", default="/", metavar="NS",
                    help="push the graph into namespace NS (topics /NS/joint_states ...; "
                         "/clock stays global: give each graph its own --domain-id)")
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("replay", help="republish a bag with its /clock")
    sp.add_argument("bag", metavar="BAG")
    sp.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    sp.add_argument("--loop", action="store_true",
                    help="start again at the end, without the bag's plant/finished (a loop "
                         "does not end: the nodes that stop with the plant keep running)")
    sp.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    sp.add_argument("--start", type=float, default=0.0, help="skip the first S seconds")
    sp.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                    help="wait until every topic played has N subscribers before playing (at "
                         "most 30 s, the player's startup_timeout; with --topics only those)")
    sp.set_defaults(func=cmd_replay)

    sp = sub.add_parser("bag-repair", help="rewrite summary and metadata.yaml of a bag whose "
                                           "recorder was killed")
    sp.add_argument("bags", nargs="+", metavar="BAG")
    sp.set_defaults(func=cmd_bag_repair)

    sp = sub.add_parser("report", help="figures and metrics (Markdown, JSON, HTML) from bags")
    sp.add_argument("bags", nargs="+", metavar="BAG")
    sp.add_argument("--out", default="report", metavar="DIR",
                    help="output directory (default: report)")
    sp.add_argument("--no-animation", action="store_true", help="skip the GIF")
    sp.add_argument("--workers", type=_count, metavar="N",
                    help="processes drawing the figures (default: one per core; 1: in this "
                         "process); the files do not depend on it")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("paper", help="the main job: every simulation study of the paper "
                                      "through the ROS graph, recorded, then the report")
    sp.add_argument("--out", default="paper", metavar="DIR",
                    help="output directory: bags/, logs/, report/ (default: ./paper)")
    sp.add_argument("--duration", type=float, help="shorten every run to S seconds (checks)")
    sp.add_argument("--only", nargs="+", metavar="NAME", help="only runs whose name contains")
    sp.add_argument("--force", action="store_true", help="replace bags already in --out")
    sp.add_argument("--no-animation", action="store_true", help="skip the GIF")
    sp.add_argument("--domain-id", type=_domain, help="ROS_DOMAIN_ID of the first graph (default: "
                                                  "inherited); with --jobs N the graphs running "
                                                  "at once use this one and the N-1 after it")
    sp.add_argument("--jobs", type=_count, default=min(2, os.cpu_count() or 1), metavar="N",
                    help="graphs run at once, each on its own ROS domain (default: 2 on a "
                         "machine with 2 cores or more); results do not depend on it")
    sp.set_defaults(func=cmd_paper)

    sp = sub.add_parser("serve", help="keep the nodes' imports warm for later run and paper "
                                      "commands (until Ctrl-C)",
                        description="Preload what every node process imports once and keep "
                                    "a graph's processes waiting; run and paper then start "
                                    "their nodes from it, and simulate runs in it "
                                    "(UW_MANIPULATOR_SERVER=SOCKET, or the "
                                    "default socket; UW_MANIPULATOR_SERVER= uses none). A "
                                    "server whose code differs from the command's is not used.")
    sp.add_argument("--socket", metavar="PATH", help="Unix socket to listen on (default: "
                                                     "$XDG_RUNTIME_DIR/uw_manipulator/server.sock"
                                                     " or /tmp/uw_manipulator-UID/server.sock)")
    sp.set_defaults(func=cmd_serve)

    sp = sub.add_parser("shm-clean", help="remove the Fast DDS shared-memory segments of "
                                          "killed processes from /dev/shm",
                        description="Remove /dev/shm/fastrtps_* segments whose process has "
                                    "died without removing them (kill -9, a crash): those no "
                                    "live process holds the lock of. Port files are left.")
    sp.add_argument("--min-age", type=float, default=60.0, metavar="S",
                    help="only segments older than S seconds (default 60)")
    sp.add_argument("--dry-run", action="store_true", help="only count them")
    sp.set_defaults(func=cmd_shm_clean)

    # Parameter studies (INTERFACES.md, Studies; README, Studies).
    for name, func, text in (("sweep", cmd_sweep, "parameter study: controllers x samples of a "
                              "spec, on Dask, into DIR/runs.parquet and DIR/report/"),
                             ("tune", cmd_tune, "Optuna search of controller gains, robust over "
                              "model mismatch, into DIR/best.yaml")):
        sp = sub.add_parser(name, help=text, description=text)
        sp.add_argument("spec", metavar="SPEC.yaml")
        sp.add_argument("--out", metavar="DIR", help="output directory (default: the spec's name)")
        where = sp.add_mutually_exclusive_group()
        where.add_argument("--workers", type=_count, metavar="N", help="local worker processes "
                           "(default: one per core)")
        where.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler "
                           "(tcp://host:8786) instead of a local cluster")
        if name == "sweep":
            sp.add_argument("--resume", action="store_true", help="skip the runs already in DIR")
        else:
            sp.add_argument("--trials", type=_count, metavar="N", help="finished trials to reach "
                            "(default: the spec's)")
            sp.add_argument("--storage", metavar="URL", help="Optuna storage (default: "
                            "sqlite:///DIR/study.db)")
        sp.set_defaults(func=func)
    return ap


def main(argv=None) -> int:
    """``uw-manipulator``; exit 130 after Ctrl-C or SIGTERM, whenever it comes."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["node"] and len(argv) > 1 and argv[1] in EXECUTABLES:
        # Everything after EXE is the node's (its own --help included); before any heavy
        # import: the node's entry point takes the signals over at once (a stop: exit 0).
        from uw_manipulator.nodes import _boot
        return _boot.run(argv[1], argv[2:])
    # First of all (a signal before this is lost or kills us): SIGTERM stops a graph as cleanly
    # as Ctrl-C, and a background job, which inherits SIGINT ignored, still answers Ctrl-C
    # (`run … &` then `kill -INT`: a SIGINT in the argument parsing was dropped).
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return _main(argv)
    except KeyboardInterrupt:       # before a command took the signals over (its imports)
        print("uw-manipulator: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str]) -> int:
    ap = build_parser()
    args, rest = ap.parse_known_args(argv)
    if rest and args.command not in ("node",):
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    if args.command in SERVED:
        # A warm server runs it with everything loaded; None: there is none to use (or we
        # are that server's process).
        from uw_manipulator import serverlink
        code = serverlink.run_command(argv)
        if code is not None:
            return code
    if args.command == "node":
        try:
            return cmd_node(args)
        except CliError as exc:
            print(f"uw-manipulator node: error: {exc}", file=sys.stderr)
            return 1
    from uw_manipulator.bag import BagError
    from uw_manipulator.domainclaim import DomainBusy
    from uw_manipulator.schema import ParameterError

    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"uw-manipulator {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if _from_an_interrupt(exc):
            print(f"uw-manipulator {args.command}: interrupted", file=sys.stderr)
            return 130
        if isinstance(exc, (CliError, ParameterError, ValueError, OSError, BagError,
                            DomainBusy)):
            # OSError: a --params that is a directory, a file we may not read, a full disk.
            print(f"uw-manipulator {args.command}: error: {exc}", file=sys.stderr)
            return 1
        raise


def entry() -> None:
    """The ``uw-manipulator`` script: :func:`main`, then the process's exit.

    A command that loaded rclpy (``run``, ``paper``, ``replay``: their progress monitor or
    player, closed by then) ends with ``os._exit`` once its output is flushed, as the nodes do
    (:mod:`uw_manipulator.nodes._boot`): the interpreter's teardown of rclpy and Fast DDS
    (module clean-up, Fast DDS's factory destructor, which sleeps 100 ms) took 0.12 s after
    the last line of every such command and releases nothing that outlives the process."""
    code = main()
    if "rclpy" in sys.modules and isinstance(code, int):
        from uw_manipulator.nodes import _boot
        _boot.end_process(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
