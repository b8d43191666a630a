"""The bridge process: an FR3 under pylibfranka torque control, on the same wire as plant_sim.

One thread runs the robot's 1 kHz loop (``readOnce`` blocks until the robot's
next state, so the robot paces it); Zenoh callbacks only queue samples. Phases
of one torque-control motion:

  move   quintic from wherever the arm is to the reference's first pose
  hold   PD hold there while the bridge says ready and waits for the runner's start
  run    newest valid command in force (zero-order hold), states at the control rate
  stop   damped stop (end of run, watchdog, runner's stop, hard joint limit, a failed
         terminate_on_failure criterion), then
         ``motion_finished`` so libfranka ends the motion cleanly

Mirrors plant_sim's realtime clock: state k is sampled at run cycle k*sub
(robot cycles, so seq = control step index), stamps are wall-clock ns, each
newly applied command gets a Status(running, applied_command_seq,
applied_state_seq, applied_at_ns), and the last Status carries the same
summary keys. Wire torques include gravity; the FCI adds gravity itself, so
the bridge subtracts its pinocchio gravity model (the same MJCF the controller
uses) before the safety guard and ``writeOnce``.
"""

from __future__ import annotations

import argparse
import collections
import gc
import queue
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from fr3_bridge import motion
from fr3_bridge.connect import RobotUnreachable, connect
from fr3_bridge.priority import raise_priority
from fr3_bridge.safety import TorqueGuard
from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.contract.errors import NOT_MADE
from harness.model.dynamics import gravity, pin_robot
from harness.model.monitor import CriterionMonitor
from harness.model.reference import load_reference
from harness.model.robots import load_robot
from harness.transport.endpoint import PlantEndpoint
from harness.transport.node import Node, parse_node_command

STOP_MIN_S = 0.05
STOP_MAX_S = 1.5
ROBOT = "fr3"


@dataclass
class _Motion:
    """Where one torque-control motion is: its phase and what the phases hand each other."""

    q_start: np.ndarray
    sub: int  # robot cycles per control step
    total: int  # robot cycles of the run phase
    watchdog_ns: int
    first_grace_ns: int  # before the first command: the runner's start may still be on its way
    phase: str = "move"  # move | hold | run | stop
    mover: motion.StartMove | None = None
    t_phase: float = 0.0  # robot time (s) at the phase's start
    announcer: threading.Thread | None = None
    run_i: int = 0
    t_run0: int = 0
    stop_reason: str = ""
    outcome: str = vocab.FINISHED

    def stop(self, reason: str, outcome: str, t_robot: float) -> None:
        self.phase, self.stop_reason, self.outcome, self.t_phase = "stop", reason, outcome, t_robot


class Bridge:
    def __init__(self, node: Node, scenario, ref, args: argparse.Namespace) -> None:
        self.node, self.sc, self.ref, self.args = node, scenario, ref, args
        self.robot = load_robot(ROBOT)
        self.pin = pin_robot(self.robot)
        self.monitor = CriterionMonitor(scenario, self.robot, ref)
        self.names = self.robot.joint_names
        self.guard = TorqueGuard(self.robot.tau_max, self.robot.tau_rate_max or 1000.0,
                                 self.robot.q_min, self.robot.q_max)
        self.commands: queue.SimpleQueue = node.subscribe(wire.COMMAND)
        # the 1 kHz stream must never block the robot loop: drop, do not wait, when Zenoh's queue is full
        self._raw_pub = node.session.declare_publisher(wire.key(node.ns, wire.STATE_RAW),
                                                       congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._raw_seq = 0
        self._raw_key = wire.key(node.ns, wire.STATE_RAW)
        for ch in (wire.STATE, wire.EVENT, wire.STATUS):
            node.publisher(ch)  # declared now: a first declaration inside the 1 kHz loop costs milliseconds
        self.target = np.zeros(self.robot.nq)  # full torque (gravity included) of the command in force
        self.have_command = False
        self.last_fresh_ns: int | None = None
        # the plant side of the wire; its counters' extra holds the bridge's own (cycles, guard, stop reason)
        self.endpoint = PlantEndpoint(node, self.robot.nq, echo=True)
        self.counters = self.endpoint.counters
        self.counters.commands_pending = 0
        self.x = self.counters.extra
        self.x.update(rate_limited_cycles=0, guard_cycles=0, cycles=0)
        self._periods: list[float] = []
        self._compute: list[float] = []
        self._success: list[float] = []
        # the last second of (phase, wait in readOnce, our compute, writeOnce), ms: told with a libfranka error
        self.recent: collections.deque = collections.deque(maxlen=1000)
        self._tau_d_prev: np.ndarray | None = None
        self._t_prev = 0.0
        self.max_tau_d_ratio = 0.0  # max |tau_J_d| / limit as the robot reports it
        self.max_tau_d_rate = 0.0  # max |d tau_J_d| / 1 ms as the robot reports it, Nm/s

    # ---------------------------------------------------------------- wire

    def event(self, kind: str, severity: str, detail: str, now: int | None = None, throttle: bool = False) -> None:
        self.endpoint.event(kind, severity, detail, now, throttle)

    def publish_raw(self, st, now: int) -> None:
        msg = wire.JointState(now, self.names, np.asarray(st.q), np.asarray(st.dq), np.asarray(st.tau_J_d),
                              frame_id=f"robot_time_ns={int(round(st.time.to_sec() * 1e9))}")
        payload = msg.encode()
        self._raw_pub.put(payload, attachment=auth.signed_attachment(self.node.key, self._raw_key, self._raw_seq, payload))
        self._raw_seq += 1

    def accept(self, sample, now: int) -> None:
        cmd, _state_seq = self.endpoint.receive(sample, now)
        if cmd is not None and self.endpoint.apply(cmd, now):
            self.target[:] = cmd.effort
            self.have_command = True
            self.last_fresh_ns = now

    def drain(self, now: int, take: bool, late: bool = False) -> None:
        """Empty the command queue, applying what arrived when ``take``; ``late``: commands that arrived after
        the run ended count as still pending (in flight), not as lost."""
        while True:
            try:
                sample = self.commands.get_nowait()
            except queue.Empty:
                return
            if take:
                self.accept(sample, now)
            elif late:
                self.counters.commands_pending += 1

    # ---------------------------------------------------------------- the loop

    def audit(self, st) -> None:
        """What the robot says it was sent: the proof that the guard held (tests read it from the summary)."""
        tau_d, t = np.asarray(st.tau_J_d), st.time.to_sec()
        self.max_tau_d_ratio = max(self.max_tau_d_ratio, float(np.max(np.abs(tau_d) / self.robot.tau_max)))
        if self._tau_d_prev is not None and t > self._t_prev:
            # per robot cycle: a state we never saw must not count as one cycle's step
            self.max_tau_d_rate = max(self.max_tau_d_rate, float(np.max(np.abs(tau_d - self._tau_d_prev))) / (t - self._t_prev))
        self._tau_d_prev, self._t_prev = tau_d, t

    # ---------------------------------------------------------------- the phases, one cycle each

    def _move(self, m: "_Motion", q: np.ndarray, dq: np.ndarray, t_robot: float, now: int) -> np.ndarray:
        if m.mover is None:
            m.mover = motion.StartMove(q, m.q_start)
            m.t_phase = t_robot
            self.event(vocab.START_MOVE, vocab.INFO, f"moving to the reference's first pose over {m.mover.duration_s:.1f} s "
                       f"(largest joint move {np.max(np.abs(m.q_start - q)):.3f} rad)", now)
        fci = m.mover.torque(t_robot - m.t_phase, q, dq)
        if m.mover.settled(t_robot - m.t_phase, q, dq):
            m.phase = "hold"
            self.event(vocab.START_POSE_REACHED, vocab.INFO,
                       f"max joint error {np.max(np.abs(q - m.q_start)):.4f} rad; ready", now)
            m.announcer = threading.Thread(target=self.node.announce_and_wait, args=(self.args.start_timeout,),
                                           daemon=True)
            m.announcer.start()
        elif t_robot - m.t_phase > m.mover.duration_s + 5.0:
            self.event(vocab.START_MOVE_FAILED, vocab.ERROR, f"arm did not settle at the start pose: error "
                       f"{np.round(q - m.q_start, 4).tolist()} rad", now)
            m.stop("start move failed", vocab.ABORTED, t_robot)
            fci = motion.stop_torque(dq)
        self.drain(now, take=False)
        return fci

    def _hold(self, m: "_Motion", q: np.ndarray, dq: np.ndarray, t_robot: float, now: int) -> np.ndarray:
        fci = motion.hold_torque(m.q_start, q, dq)
        self.drain(now, take=False)
        if self.node.started.is_set():
            m.phase, m.run_i, m.t_run0 = "run", 0, now
        elif self.node.stopped.is_set() or (m.announcer is not None and not m.announcer.is_alive()):
            m.stop("no start from the runner", vocab.ABORTED, t_robot)
        return fci

    def _run(self, m: "_Motion", q: np.ndarray, dq: np.ndarray, g: np.ndarray, t_robot: float, now: int,
             fci: np.ndarray | None) -> np.ndarray | None:
        """The controller's torque in force (or a hold before its first command); None once the run stops."""
        self.drain(now, take=True)
        if m.run_i % m.sub == 0:
            tau_now = self.guard.last + g  # the torque in force, gravity included
            k = m.run_i // m.sub
            self.endpoint.sent_state(k)  # first: the answer may be back before publish returns
            self.node.publish(wire.STATE, wire.JointState(now, self.names, q.copy(), dq.copy(), tau_now,
                                                          frame_id=f"robot_time_ns={int(round(t_robot * 1e9))}"),
                              seq=k)
            why = self.monitor.observe(k, q, dq, tau_now)
            if why is not None:  # a terminate_on_failure criterion failed on this state: the motion stops
                self.event(vocab.CRITERION_FAILED, vocab.ERROR, why, now)
                m.stop("criterion failed", vocab.ABORTED, t_robot)
                return fci
        silent_since = self.last_fresh_ns if self.last_fresh_ns is not None else m.t_run0
        limit = m.watchdog_ns if self.last_fresh_ns is not None else m.first_grace_ns
        if now - silent_since > limit:
            silence_ms = (now - silent_since) / 1e6
            self.x["watchdog_silence_ms"] = silence_ms
            self.event(vocab.WATCHDOG, vocab.ERROR, f"no fresh command for {silence_ms:.1f} ms (limit {limit / 1e6:.0f} ms): "
                       "damped stop, motion ends", now)
            m.stop("watchdog", vocab.ABORTED, t_robot)
        elif self.node.stopped.is_set():
            m.stop("runner stop", vocab.ABORTED, t_robot)
        elif m.run_i >= m.total:
            m.stop("end of run", m.outcome, t_robot)
        else:
            m.run_i += 1
            return (self.target - g) if self.have_command else motion.hold_torque(m.q_start, q, dq)
        return fci

    def _report_guard(self, m: "_Motion", rep, fci: np.ndarray, g: np.ndarray, t_robot: float, now: int) -> None:
        """Count and report what the safety guard did this cycle; a hard joint limit stops the motion."""
        if m.phase == "run" and rep.clamped:
            self.counters.clamped_steps += 1
            over = np.flatnonzero(np.abs(fci) > self.robot.tau_max)
            self.event(vocab.TORQUE_CLAMPED, vocab.WARN, f"joints {over.tolist()} commanded "
                       f"{np.round(fci[over] + g[over], 2).tolist()} Nm (gravity incl.), limits "
                       f"{self.robot.tau_max[over].tolist()} Nm", now, throttle=True)
        if rep.rate_limited:
            self.x["rate_limited_cycles"] += 1
            if m.phase == "run":
                self.event(vocab.TORQUE_RATE_LIMITED, vocab.WARN, f"step above {self.guard.step_max * 1e3:.0f} Nm/s held back",
                           now, throttle=True)
        if rep.guarded:
            self.x["guard_cycles"] += 1
            self.event(vocab.JOINT_LIMIT_GUARD, vocab.WARN, f"joints {rep.guarded} inside the {0.1:g} rad margin: "
                       "torque towards the limit withheld", now, throttle=True)
        if rep.at_hard_limit and m.phase in ("run", "move", "hold"):
            self.event(vocab.JOINT_LIMIT, vocab.ERROR, f"joints {rep.at_hard_limit} within 0.02 rad of a limit: damped stop", now)
            m.stop("joint limit", vocab.ABORTED, t_robot)

    def run(self, ctl, q_start: np.ndarray) -> str:
        """One torque-control motion through move, hold, run and stop; returns the outcome."""
        import pylibfranka as pf

        sc = self.sc
        m = _Motion(q_start, sc.substeps, sc.n_steps * sc.substeps, int(sc.watchdog_limit_ms * 1e6),
                    int(sc.lockstep_timeout_s * 1e9))
        last_pc: float | None = None
        g = np.zeros(self.robot.nq)
        while True:
            t_wait = time.perf_counter()
            st, _dur = ctl.readOnce()
            pc = time.perf_counter()
            now = time.time_ns()
            if last_pc is not None and m.phase == "run":
                self._periods.append(pc - last_pc)
                self._success.append(st.control_command_success_rate)
            last_pc = pc
            self.x["cycles"] += 1
            t_robot = st.time.to_sec()
            q, dq = np.asarray(st.q), np.asarray(st.dq)
            self.audit(st)
            self.publish_raw(st, now)
            g[:] = gravity(self.pin, q)
            fci = None
            # a phase may hand over to the next within the cycle (hold -> run, run -> stop)
            if m.phase == "move":
                fci = self._move(m, q, dq, t_robot, now)
            elif m.phase == "hold":
                fci = self._hold(m, q, dq, t_robot, now)
            if m.phase == "run":
                fci = self._run(m, q, dq, g, t_robot, now, fci)
            finish = False
            if m.phase == "stop":
                self.drain(now, take=False, late=True)
                fci = motion.stop_torque(dq)
                elapsed = t_robot - m.t_phase
                finish = (elapsed >= STOP_MIN_S and float(np.max(np.abs(dq))) < motion.STOPPED_RADS) or elapsed >= STOP_MAX_S
            out, rep = self.guard(fci, q, dq, np.asarray(st.tau_J_d))
            if m.phase == "run":
                self._compute.append(time.perf_counter() - pc)
            self._report_guard(m, rep, fci, g, t_robot, now)
            cmd = pf.Torques(out.tolist())
            if finish:
                cmd.motion_finished = True
            t_write = time.perf_counter()
            ctl.writeOnce(cmd)
            self.recent.append((m.phase, pc - t_wait, t_write - pc, time.perf_counter() - t_write))
            if finish:
                self.x["stop_reason"] = m.stop_reason
                self.x["run_cycles"] = m.run_i
                self.event(vocab.MOTION_FINISHED, vocab.INFO if m.outcome == vocab.FINISHED else vocab.WARN,
                           f"{m.stop_reason}: arm stopped (max joint speed {np.max(np.abs(dq)):.3f} rad/s), "
                           "torque control ended cleanly", now)
                return m.outcome

    def recent_timing(self) -> str:
        """Where the last second went: a reflex after a stall says whose stall it was."""
        if not self.recent:
            return "no cycles"
        w, c, wr = (np.array([r[i] for r in self.recent]) * 1e3 for i in (1, 2, 3))
        worst = int(np.argmax(w + c + wr))
        return (f"last {len(w)} cycles: max wait for the robot's state {w.max():.1f} ms, max bridge compute "
                f"{c.max():.1f} ms, max writeOnce {wr.max():.1f} ms; worst cycle in phase {self.recent[worst][0]}")

    def finish(self, outcome: str) -> None:
        """The final status: plant_sim's counters plus the bridge's loop timing and what the robot reported."""
        def pct(xs: list[float], p: float, scale: float = 1e3) -> float | None:
            return round(float(np.percentile(xs, p)) * scale, 4) if xs else None

        self.x.update({"period_p50_ms": pct(self._periods, 50), "period_p99_ms": pct(self._periods, 99),
                 "period_max_ms": pct(self._periods, 100), "compute_p99_ms": pct(self._compute, 99),
                 "success_rate_min": round(min(self._success), 4) if self._success else None,
                 "success_rate_mean": round(float(np.mean(self._success)), 4) if self._success else None,
                 "robot_tau_J_d_max_ratio": round(self.max_tau_d_ratio, 6),
                 "robot_tau_J_d_max_rate_nm_s": round(self.max_tau_d_rate, 3)})
        self.endpoint.finish(outcome, time.time_ns())


def _errors(robot) -> str:
    try:
        s = robot.read_once()
        return f"current errors [{s.current_errors}], last motion errors [{s.last_motion_errors}]"
    except Exception as exc:  # the connection itself may be gone
        return f"robot state unreadable: {exc}"


def main(argv: list[str] | None = None) -> int:
    def bridge_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--robot-ip", required=True, help="the FR3's (or franka-sim's) address")
        p.add_argument("--realtime", action="store_true", help="require a real-time kernel (libfranka kEnforce)")
        p.add_argument("--recover", action="store_true", help="run libfranka's automatic error recovery after an error")
        p.add_argument("--max-start-move", type=float, default=1.5,
                       help="refuse to move to the start pose when a joint is further than this, rad")
        p.add_argument("--connect-timeout", type=float, default=3.0, help="seconds to wait for the robot to answer")

    args, scenario = parse_node_command("python -m fr3_bridge", "FR3 bridge (pylibfranka) speaking the HIL wire.", argv,
                                        bridge_arguments, robots=load_robot, resolve_controller=False)
    if scenario.robot != ROBOT or scenario.clock != "realtime":
        print(f"fr3_bridge: scenario {scenario.name} needs robot: fr3 and clock: realtime "
              f"(has {scenario.robot}, {scenario.clock}); a real arm has no lockstep", file=sys.stderr)
        return NOT_MADE
    ref = load_reference(args.reference, scenario)
    node = Node(vocab.PLANT, args.ns, args.port, args.zenoh_config, args.listen_port, tuple(args.connect_port),
                key=args.run_key)
    robot = None
    try:
        bridge = Bridge(node, scenario, ref, args)
        try:
            robot = connect(args.robot_ip, args.realtime, args.connect_timeout)
        except RobotUnreachable as exc:
            print(f"fr3_bridge: {exc}", file=sys.stderr)
            node.event(vocab.ROBOT_UNREACHABLE, time.time_ns(), vocab.ERROR, str(exc))
            node.status(vocab.ABORTED, detail=str(exc))
            return NOT_MADE
        if scenario.disturbances or scenario.jitter != type(scenario.jitter)():
            bridge.event(vocab.SCENARIO_IGNORED, vocab.WARN, "disturbances and injected jitter are plant_sim features: "
                         "a real arm gets neither from the bridge")
        state = robot.read_once()
        q0 = np.asarray(state.q)
        far = np.abs(ref.q[0] - q0)
        if float(far.max()) > args.max_start_move:
            msg = (f"robot {args.robot_ip}: arm at {np.round(q0, 3).tolist()} is {far.max():.2f} rad from the "
                   f"start pose on joint {int(far.argmax())} (limit --max-start-move {args.max_start_move}): "
                   "move it closer first")
            print(f"fr3_bridge: {msg}", file=sys.stderr)
            node.status(vocab.ABORTED, detail=msg)
            return NOT_MADE
        import pylibfranka as pf

        if not args.realtime:
            print(f"fr3_bridge: {raise_priority()}", file=sys.stderr, flush=True)
        # readOnce releases the GIL while it waits; getting it back can take a whole switch interval
        # (5 ms by default) when a Zenoh callback thread holds it: bound that wait well under a cycle
        sys.setswitchinterval(2e-4)
        outcome = vocab.ABORTED
        try:
            ctl = robot.start_torque_control()
            # no collector pauses inside the loop (a gen-2 pass takes milliseconds); the loop's garbage is
            # acyclic numpy temporaries that reference counting frees anyway
            gc.collect()
            gc.disable()
            try:
                outcome = bridge.run(ctl, np.asarray(ref.q[0], float))
            finally:
                gc.enable()
        except (pf.ControlException, pf.CommandException, pf.NetworkException, RuntimeError) as exc:
            bridge.event(vocab.LIBFRANKA_ERROR, vocab.ERROR, f"{type(exc).__name__}: {exc}; {_errors(robot)}; "
                         f"{bridge.recent_timing()}")
            outcome = vocab.ABORTED
            if args.recover:
                try:
                    robot.automatic_error_recovery()
                    bridge.event(vocab.ERROR_RECOVERY, vocab.INFO, f"automatic error recovery done; {_errors(robot)}")
                except Exception as rexc:  # recovery can fail (e.g. the stop button is pressed)
                    bridge.event(vocab.ERROR_RECOVERY, vocab.ERROR, f"automatic error recovery failed: {rexc}")
        bridge.finish(outcome)
        time.sleep(0.05)  # let the last samples leave before the session closes
        return 0 if outcome == vocab.FINISHED else 1
    finally:
        if robot is not None:
            try:
                robot.stop()
            except Exception:  # nothing running, or the connection is gone: stopping is moot
                pass
        node.close()
