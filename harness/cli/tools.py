"""The ``hil`` subcommands for many runs and old logs: suite, search, check, replay, audit."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from harness.contract.errors import CHECK_FAILED, NOT_MADE, PASSED, Interrupted, LogError, SearchError, SuiteError
from harness.contract.vocabulary import Clock
from harness.evaluate.verdict import ERROR


def _cmd_suite(args: argparse.Namespace) -> int:
    from harness.run.executor import parse_arms, run_suite
    from harness.run.signals import stop_on_signals

    if args.update_baseline and not args.baseline:
        raise SuiteError("--update-baseline needs --baseline FILE (the file to write)")
    if args.resume and args.out:
        raise SuiteError("--resume OUT writes into OUT: give it without --out")
    if args.cluster and args.arm:
        raise SuiteError("--arm is for local runs; on a cluster each worker names its arms (hil worker --arm)")
    arms = parse_arms(args.arm)
    cluster = None
    if args.cluster:  # only then: a local suite imports and starts no Dask
        from harness.run.cluster import ClusterRun

        cluster = ClusterRun(args.cluster)  # an unreachable scheduler fails here, before anything is written
    with stop_on_signals() as stop:
        try:
            res = run_suite(args.suite, jobs=args.jobs, out=args.out, baseline=args.baseline,
                            update_baseline=args.update_baseline, say=lambda s: print(s, file=sys.stderr, flush=True),
                            interrupt=stop.event, cluster=cluster, arms=arms, resume=args.resume,
                            history=args.history, cold=args.cold)
        except Interrupted as exc:  # a signal while the suite was being expanded: its own exit status
            raise Interrupted(str(exc), stop.signum or signal.SIGINT) from None
    c = res.counts()
    print(f"{'PASS' if res.passed else 'FAIL'}  suite {res.name}: {c['passed']}/{c['total']} passed, {c['failed']} failed checks, "
          f"{c['regressed']} regressed, {c['errors']} could not run, {res.wall_s:.1f} s with {res.jobs} worker(s)"
          + (f" on {res.cluster}" if res.cluster else ""))
    for r in res.results:
        if r.ok:
            continue
        why = (r.error.splitlines() or ["?"])[0] if r.verdict == ERROR else "; ".join(
            [c["message"] for c in r.failed_checks] + [g["text"] for g in r.regressions] + r.problems[:1])
        print(f"  {r.verdict.upper():5} {r.id}: {why}")
    for r in res.results:
        if r.attempts > 1:
            print(f"  RETRY {r.id}: {r.problems[-1] if r.problems else f'ran {r.attempts} times'}")
    from harness.present.suite_report import flaky_reasons

    for sid, why in flaky_reasons(res).items():
        print(f"  FLAKY {sid}: {why}")
    if res.baseline_written:
        print(f"  baseline written: {res.baseline_written}")
    print(f"  report: {res.out / 'index.html'}  (junit.xml, summary.json next to it)")
    if res.interrupted:
        print(f"  interrupted: {len(res.results)} scenario(s) reported, {res.not_run} not run")
        return stop.exit_status
    return PASSED if res.passed else CHECK_FAILED


def _cmd_worker(args: argparse.Namespace) -> int:
    from harness.run.cluster import run_worker

    return run_worker(args.scheduler, args.arm, args.nthreads, args.name)


def _cmd_search(args: argparse.Namespace) -> int:
    import shlex

    from harness.run.search import search
    from harness.run.signals import stop_on_signals

    command = "hil search " + shlex.join([str(args.scenario), *[f"--vary={v}" for v in args.vary],
                                          f"--budget={args.budget}", f"--seed={args.seed}"])
    if args.cluster and args.jobs:
        raise SearchError("--jobs is for worker slots here; on a cluster the workers' threads are the slots")
    cluster = None
    if args.cluster:  # only then: a search here imports and starts no Dask
        from harness.run.cluster import ClusterRun

        cluster = ClusterRun(args.cluster)  # an unreachable scheduler fails here, before anything is written
    with stop_on_signals() as stop:
        try:
            res = search(args.scenario, args.vary, budget=args.budget, out=args.out, seed=args.seed,
                         say=lambda s: print(s, file=sys.stderr, flush=True), interrupt=stop.event, command=command,
                         jobs=args.jobs, cluster=cluster)
        except Interrupted as exc:  # the signal's own exit status, as hil run gives
            raise Interrupted(str(exc), stop.signum or signal.SIGINT) from None
    n = len(res.points)
    errors = sum(p.verdict == "error" for p in res.points)
    tail = f" ({errors} point(s) did not validate)" if errors else ""
    if res.speculative:
        tail += f" (+{len(res.speculative)} run(s) ahead of the search it did not ask for)"
    if res.worst is None:
        print(f"PASS  search {Path(res.scenario).name}: no failing scenario in {n} run(s) within "
              f"{'; '.join(v.text for v in res.varies)}, {res.wall_s:.0f} s{tail}")
    else:
        first = res.first_failure
        print(f"FAIL  search {Path(res.scenario).name}: smallest failing point "
              f"{' '.join(f'{k}={v}' for k, v in res.worst.values.items())} (first failing found: "
              f"{' '.join(f'{k}={v}' for k, v in first.values.items()) if first else '-'}), {n} run(s), "
              f"{res.wall_s:.0f} s{tail}")
        print(f"  {res.worst.why}")
        print(f"  scenario: {res.worst_path}")
    print(f"  every point: {res.out / 'search.json'}")
    if res.interrupted:
        print(f"  interrupted after {n} run(s)")
        return stop.exit_status
    return CHECK_FAILED if res.worst is not None else PASSED


def _cmd_check(args: argparse.Namespace) -> int:
    from harness.evaluate.checks import check_log, load_rules, scenario_of
    from harness.evaluate.verdict import FAIL, PASS, SKIP
    from harness.log.reader import read_log

    rules = load_rules(args.rules)
    log = read_log(args.log)
    try:
        scenario = scenario_of(log)
    except ValueError as exc:
        raise LogError(str(exc)) from None
    results = check_log(log, rules, scenario=scenario)
    for r in results:
        print(r.line())
    n = {k: sum(r.verdict == k for r in results) for k in (PASS, FAIL, SKIP)}
    print(f"{'FAIL' if n[FAIL] else 'PASS'}  {n[PASS]} passed, {n[FAIL]} failed, {n[SKIP]} skipped  {args.log}")
    return CHECK_FAILED if n[FAIL] else PASSED


def _cmd_replay(args: argparse.Namespace) -> int:
    from harness.log.replay import replay_log

    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.live is None:
        stats = replay_log(args.log, speed=args.speed, ns=args.ns, port=args.port, zenoh_config=args.zenoh_config,
                           wait_s=args.wait, say=say)
        print(stats)
        return PASSED
    from harness.present.live import QUEUE_SAMPLES, parse_address, view_of_log

    host, port = parse_address(args.live)
    with view_of_log(args.log, host, port) as view:
        say(f"live view: ws://{host}:{view.port} (Foxglove); waiting up to {args.wait:g} s for a viewer ...")
        view.wait_viewer(args.wait)
        stats = replay_log(args.log, speed=args.speed, ns=args.ns, port=args.port, zenoh_config=args.zenoh_config,
                           wait_s=0, say=say, tap=view.feed)
        view.flush()
        if view.dropped:
            say(f"live view: {view.dropped} messages not shown (the view fell {QUEUE_SAMPLES} behind)")
    print(stats)
    return PASSED


def _cmd_audit(args: argparse.Namespace) -> int:
    from controller.process import recompute_commands  # the CLI is where harness and controller meet
    from harness.evaluate.audit import audit_log
    from harness.log.signing import load_public_key

    report = audit_log(args.log, recompute=recompute_commands, public_key=load_public_key(args.key) if args.key else None)
    print(report)
    if not report.readable:
        return NOT_MADE
    return PASSED if report.passed else CHECK_FAILED


def _cmd_keygen(args: argparse.Namespace) -> int:
    from harness.log.signing import generate_keypair

    priv, pub = generate_keypair(args.out)
    print(f"private key {priv} (keep it; mode 0600), public key {pub} (give it to auditors)")
    return PASSED


def _cmd_conform(args: argparse.Namespace) -> int:
    from harness.run.conform import conform

    c = conform(args.command, robot=args.robot, clock=args.clock, duration_s=args.duration, out=args.out,
                timeout_s=args.timeout, say=lambda s: print(s, file=sys.stderr, flush=True))
    for chk in c.checks:
        print(chk.line())
    print(f"{'PASS' if c.passed else 'FAIL'}  conformance of {args.command!r} ({args.robot}, {args.clock}); "
          f"controller exit {c.controller_exit}; log {c.log_path}; controller output {c.controller_log}")
    if not c.passed and c.controller_log is not None:
        lines = c.controller_log.read_text(errors="replace").splitlines()[-15:]
        if lines:
            print("controller output (last lines):\n" + "\n".join(lines))
    return PASSED if c.passed else CHECK_FAILED


def add_commands(sub) -> None:
    """The suite, search and log tools' subcommands, in the order ``hil --help`` lists them."""
    _add_conform(sub)
    _add_suite_and_worker(sub)
    _add_search(sub)
    _add_log_tools(sub)


def _add_conform(sub) -> None:
    from harness.run.conform import EXIT_CONTRACT

    f = sub.add_parser("conform", help="check that an external controller speaks the wire (docs/wire.md)",
                       description="Run a short scenario with controller kind external (a real run's defaults: "
                       "watchdog, latency deadline, lockstep timeout), start COMMAND once the run's connect.json exists "
                       "({connect} in COMMAND is its path; its output goes to the run folder's controller.log), and judge "
                       "the controller: joined (ready, signed with the run key, this wire version), every state answered "
                       "exactly once and by its own seq, one finite value per joint within the torque limits, within the "
                       f"deadline, nothing refused; exit status: {EXIT_CONTRACT}. Exits 1 when the controller fails one of "
                       "these, 2 when the run could not be made.")
    f.add_argument("command", help='the controller\'s command line, e.g. "python my_ctl.py {connect}"')
    f.add_argument("--robot", default="serial_3r")
    f.add_argument("--clock", choices=[c.value for c in Clock], default=Clock.LOCKSTEP.value)
    f.add_argument("--duration", type=float, default=2.0, help="seconds of run (default 2)")
    f.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the controller to join")
    f.add_argument("--out", type=Path, default=Path("runs"))
    f.set_defaults(fn=_cmd_conform)


def _add_suite_and_worker(sub) -> None:
    s = sub.add_parser("suite", help="run a suite of scenarios in parallel, with reports and regression checks",
                       description="Run every scenario of a suite file in parallel worker processes; write index.html, "
                       "junit.xml and summary.json. Exits 1 when a check fails, a run cannot be made or a metric regressed.")
    s.add_argument("suite", type=Path, help="suite YAML file (e.g. scenarios/nightly.yaml)")
    s.add_argument("--jobs", "-j", type=int, default=2, help="scenarios run at once (default 2)")
    s.add_argument("--cold", action="store_true", help="a fresh worker process per scenario, its plant and controller "
                   "started cold (default: each job slot keeps one worker, whose runs fork their processes from a "
                   "server that has imported them: the same runs, less start-up)")
    s.add_argument("--out", type=Path, help="output folder (default runs/suite-NAME-STAMP)")
    s.add_argument("--baseline", type=Path, help="baseline JSON to compare the metrics with")
    s.add_argument("--update-baseline", action="store_true", help="write this run's metrics to --baseline instead of comparing")
    s.add_argument("--cluster", metavar="tcp://HOST:PORT", help="run the jobs on the workers of this Dask scheduler "
                   "(dask scheduler; workers: hil worker) instead of --jobs local processes")
    s.add_argument("--arm", action="append", metavar="NAME=ROBOT_IP", help="an arm this machine drives, for "
                   "plant: fr3 scenarios (one at a time per arm; repeat for more arms); local runs only")
    s.add_argument("--resume", type=Path, metavar="OUT", help="the output folder of an earlier run of this suite: "
                   "run only the scenarios it did not finish (pass or fail), into it")
    s.add_argument("--history", type=Path, metavar="DIR", help="keep each night's summary in DIR; the report plots "
                   "each scenario's key metrics over the last nights and marks where the baseline changed")
    s.set_defaults(fn=_cmd_suite)

    w = sub.add_parser("worker", help="a Dask worker for hil suite --cluster, with the arms it owns",
                       description="distributed's own worker (dask worker) in this process, one process with "
                       "--nthreads scenario slots; each --arm NAME=ROBOT_IP becomes the resource arm-NAME, so plant: "
                       "NAME scenarios run here, one at a time per arm, on that address. `dask worker ADDR "
                       "--resources arm-fr3=1` with HIL_ARMS=fr3=IP in its environment is the same.")
    w.add_argument("--scheduler", required=True, metavar="tcp://HOST:PORT", help="the Dask scheduler's address")
    w.add_argument("--arm", action="append", metavar="NAME=ROBOT_IP", help="an arm this worker drives (repeatable)")
    w.add_argument("--nthreads", type=int, default=1, help="scenarios run at once on this worker (default 1)")
    w.add_argument("--name", help="the worker's name in reports (default: its address)")
    w.set_defaults(fn=_cmd_worker)


def _add_search(sub) -> None:
    h = sub.add_parser(
        "search", help="look for a failing scenario within bounds on its fields (hypothesis), shrunk to the smallest",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Hypothesis picks points within the --vary bounds; each is a real run of SCENARIO with those "
        "fields set (OUT/NNN-NAME/). A failing one is shrunk toward the simplest values (floats toward 0 or the bound "
        "nearest it, whole numbers first; ints likewise; choices toward the first), and the smallest failing "
        "scenario is written to OUT/NAME-worst.yaml, which hil run accepts and which fails. With --jobs or --cluster "
        "the points run on a suite's executors, the point hypothesis asks for beside those it will ask next: the "
        "same search as one point at a time. Exits 1 when a failing scenario was found, 0 when none was within the "
        "budget, 2 on bad input.",
        epilog="RANGE:\n"
        "  LOW:HIGH   floats in [LOW, HIGH]; integers when both ends are integers (seed=0:100)\n"
        "  A,B,...    one of these values, each read as YAML (computed_torque,koopman_mpc)\n"
        "FIELD is a dotted path into the scenario, defaults included (disturbances.0.gain: list index 0).\n\n"
        "example:\n"
        "  hil search scenarios/computed_torque.yaml --vary jitter.command_latency.constant_ms=0:60 --budget 16\n"
        "  hil search scenarios/ct_d1.yaml --vary disturbances.0.gain=-0.9:0 --vary seed=0:100 --budget 30 --jobs 2")
    h.add_argument("scenario", type=Path, help="scenario YAML file")
    h.add_argument("--vary", action="append", required=True, metavar="FIELD=RANGE",
                   help="a field and its bounds (repeat for several); RANGE is LOW:HIGH or A,B,...")
    h.add_argument("--budget", type=int, default=20, help="runs at most, generation and shrinking together (default 20)")
    h.add_argument("--out", type=Path, help="output folder (default runs/search-NAME-STAMP)")
    h.add_argument("--seed", type=int, default=0, help="hypothesis's random seed: the same seed asks for the same "
                   "points (the scenario's own seed is a field to --vary)")
    h.add_argument("--jobs", type=int, metavar="N", help="run points N at a time on worker slots, as hil suite does "
                   "(default: one at a time in this process); the same search, the points it will ask next run "
                   "meanwhile")
    h.add_argument("--cluster", metavar="tcp://HOST:PORT", help="run the points on the workers of this Dask scheduler "
                   "(hil worker), as many at a time as they have threads")
    h.set_defaults(fn=_cmd_search)


def _add_log_tools(sub) -> None:
    c = sub.add_parser("check", help="check a log's properties (limits, sequence, latency, settling, RMSE)",
                       description="Properties checked from the log alone; each prints PASS/FAIL/SKIP with where it first "
                       "failed. Exits 1 when one fails, 2 when the log cannot be read.")
    c.add_argument("log", type=Path)
    c.add_argument("--rules", type=Path, help="YAML of rule limits (harness.evaluate.checks.Rules)")
    c.set_defaults(fn=_cmd_check)

    r = sub.add_parser("replay", help="re-publish a log on Zenoh with its original timing",
                       description="Publish every message of a log again, same bytes and sequence attachments, "
                       "on NS/<channel>; consumers connect to tcp/127.0.0.1:PORT (or use --zenoh-config).")
    r.add_argument("log", type=Path)
    r.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice as fast; 0 = as fast as possible)")
    r.add_argument("--ns", help="namespace to publish under (default: the log's)")
    r.add_argument("--port", type=int, help="loopback port to listen on (default: a free one, printed)")
    r.add_argument("--zenoh-config", help="zenoh config file instead of the loopback listener")
    r.add_argument("--wait", type=float, default=10.0, help="seconds to wait for subscribers (with --live: for a "
                   "viewer) before starting (default 10)")
    r.add_argument("--live", nargs="?", const="", metavar="HOST:PORT",
                   help="also show it in Foxglove: a WebSocket server on HOST:PORT (default 127.0.0.1:8765)")
    r.set_defaults(fn=_cmd_replay)

    a = sub.add_parser("audit", help="re-derive a run from its log: hashes, controller recompute, metrics",
                       description="Check attachments against their recorded hashes, messages against the seal, "
                       "recompute the controller's commands and the metrics. Exits 1 when anything fails.")
    a.add_argument("log", type=Path)
    a.add_argument("--key", type=Path, help="public key (from hil keygen) that must have signed the seal")
    a.set_defaults(fn=_cmd_audit)

    k = sub.add_parser("keygen", help="make an Ed25519 key pair for signing sealed logs",
                       description="Write a private key (PEM, mode 0600) to OUT and its public key to OUT.pub. Sign runs "
                       "with hil run --sign-key OUT (or $HIL_SIGN_KEY); verify with hil audit LOG --key OUT.pub.")
    k.add_argument("--out", type=Path, required=True)
    k.set_defaults(fn=_cmd_keygen)
