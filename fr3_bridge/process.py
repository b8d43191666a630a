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
the bridge subtracts its pinocchio gravity model (the arm's, with the robot
file's payload, which it tells the FCI of with setLoad) before the safety guard
and ``writeOnce``.
"""

from __future__ import annotations

import argparse
import gc
import os
import queue
import select
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import zenoh

from fr3_bridge import motion
from fr3_bridge.connect import RobotUnreachable, connect, udp_fds
from fr3_bridge.outbox import Outbox
from fr3_bridge.priority import raise_priority
from fr3_bridge.safety import TorqueGuard
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.robot_file import Payload, builtin_base, payload_of
from harness.contract.scenario import Scenario
from harness.contract.vocabulary import Clock
from harness.model.dynamics import pin_robot
from harness.model.robots import load_robot, payload_inertia
from harness.plant.lifecycle import NotMade, PlantProcess, serve
from harness.plant.watch import ArmWatch
from harness.transport.endpoint import PlantEndpoint
from harness.transport.node import EVENT_GAP_NS, Node

# the parts of a run cycle's compute (readOnce returned -> writeOnce called), timed every cycle
SECTIONS = ("state_in", "gravity", "phase", "guard", "report_torques")
STATE_WAIT_MS = 5  # no state this long: readOnce waits on (and libfranka raises its own timeout)
# the loop sleeps until this long after the last state and then waits for the next one awake (poll(0), the
# GIL let go each turn), up to AWAKE_MAX_S: a core woken from idle runs the cycle cold, and the compute p99 is
# that cold cycle (bench/bridge.md: quiet 0.139-0.143 ms awake, 0.156-0.174 asleep). It costs ~a quarter of a core
AWAKE_AFTER_S = 0.00075
AWAKE_MAX_S = 0.003
# ... only where the bridge may use this many CPUs: a busy wait at real-time priority takes its quarter core from
# everything else at normal priority. On 2 cores beside franka-sim (which needs about one itself there, at
# nice -10: fr3_bridge.emulator_process.Emulator) the sim-vs-fr3 tests failed 2 of 6 runs with the wait, 0 of 6
# without
AWAKE_MIN_CPUS = 4
STOP_MIN_S = 0.05
STOP_MAX_S = 1.5
ROBOT = "fr3"


@dataclass
class _Motion:
    """Where one torque-control motion is: its phase and what the phases hand each other."""

    q_start: np.ndarray
    sub: int  # robot cycles per control step
    total: int  # robot cycles of the run phase
    phase: str = "move"  # move | hold | run | stop
    mover: motion.StartMove | None = None
    t_phase: float = 0.0  # robot time (s) at the phase's start
    announcer: threading.Thread | None = None
    run_i: int = 0
    stop_reason: str = ""
    outcome: str = vocab.FINISHED

    def stop(self, reason: str, outcome: str, t_robot: float) -> None:
        self.phase, self.stop_reason, self.outcome, self.t_phase = "stop", reason, outcome, t_robot


def configure_load(robot, payload: Payload | None) -> None:
    """Tell the FCI the payload (libfranka setLoad: mass, centre in the flange frame, inertia): it then
    compensates its weight as it does the links', and the bridge's gravity (which holds it too) is the one
    the FCI adds. Every run sets it, so a payload of an earlier run is not left configured; the end
    effector configured in Desk is another, separate load."""
    mass = payload.mass if payload is not None else 0.0
    com = list(payload.com) if payload is not None else [0.0, 0.0, 0.0]
    inertia = payload_inertia(mass)  # the small solid sphere harness.model.robots welds on
    robot.set_load(mass, com, [inertia, 0.0, 0.0, 0.0, inertia, 0.0, 0.0, 0.0, inertia])


class _StateWait:
    """The wait for the robot's next state, GIL released: in ``poll`` on libfranka's state socket when it is known.
    Where the bridge may use AWAKE_MIN_CPUS, it sleeps until AWAKE_AFTER_S after the last state and then waits
    awake (a core woken from idle runs the cycle cold)."""

    def __init__(self, state_fd: int | None, pin_model, pin_data) -> None:
        self.poller = None
        if state_fd is not None:
            self.poller = select.poll()
            self.poller.register(state_fd, select.POLLIN)
        self.awake = len(os.sched_getaffinity(0)) >= AWAKE_MIN_CPUS if hasattr(os, "sched_getaffinity") else False
        self.pin_model, self.pin_data = pin_model, pin_data

    def until_state(self, last_pc: float | None, q: np.ndarray) -> None:
        poller = self.poller
        if poller is None:
            return
        if self.awake and last_pc is not None and not poller.poll(0):
            rest = last_pc + AWAKE_AFTER_S - time.perf_counter()
            if rest > 0:
                time.sleep(rest)
            # the last state's gravity once more, result unused: pinocchio's code and data are then
            # in cache for this cycle's (its p50 17 -> 6 us in the loop)
            pin.computeGeneralizedGravity(self.pin_model, self.pin_data, q)
            until = time.perf_counter() + AWAKE_MAX_S
            while not poller.poll(0) and time.perf_counter() < until:
                pass
        poller.poll(STATE_WAIT_MS)  # readOnce below still decides: this only waits, GIL released


class Bridge:
    def __init__(self, node: Node, scenario, ref, args: argparse.Namespace) -> None:
        self.node, self.sc, self.ref, self.args = node, scenario, ref, args
        self.robot = load_robot(ROBOT)
        # the gravity the FCI compensates: the arm's and the load it is told of (configure_load), the robot
        # file's payload; the robot file's drives do not change it
        self.payload = payload_of(scenario.robot)
        self.pin = pin_robot(load_robot(scenario.robot) if self.payload is not None else self.robot)
        self.names = self.robot.joint_names
        nq = self.robot.nq
        self.guard = TorqueGuard(self.robot.tau_max, self.robot.tau_rate_max or 1000.0,
                                 self.robot.q_min, self.robot.q_max)
        # the 1 kHz stream must never hold anything up: drop, do not wait, when Zenoh's queue is full
        raw_pub = node.session.declare_publisher(wire.key(node.ns, wire.STATE_RAW),
                                                 congestion_control=zenoh.CongestionControl.DROP, express=True)
        for ch in (wire.STATE, wire.EVENT, wire.STATUS):
            node.publisher(ch)  # declared now: a first declaration on the way out costs milliseconds
        self.tau_max = np.asarray(self.robot.tau_max, float)
        self.outbox = Outbox(node, self.names, raw_pub, self.tau_max)
        # the plant side of the wire; its counters' extra holds the bridge's own (cycles, guard, stop reason)
        self.endpoint = PlantEndpoint(node, nq, echo=True, defer=self._defer)
        # Zenoh's thread verifies and decodes each command; the loop only judges and applies what is ready
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        node.subscribe(wire.COMMAND, lambda s: self.commands.put(self.endpoint.open(s)))
        self._outbox_open = True
        self.target = np.zeros(nq)  # full torque (gravity included) of the command in force
        self.have_command = False
        self.counters = self.endpoint.counters
        self.counters.commands_pending = 0
        self.x = self.counters.extra
        self.x.update(rate_limited_cycles=0, guard_cycles=0, cycles=0)
        self.watch = ArmWatch(scenario, self.robot, ref, self.x)
        self._last_event: dict[str, int] = {}
        # the loop's working arrays, made once
        self.g = np.zeros(nq)
        self._fci = np.zeros(nq)  # the FCI torque (gravity excluded) a phase asks for
        self._tmp = np.zeros(nq)
        self.cmd = None  # the one pylibfranka.Torques the loop writes, refilled every cycle
        self._periods = self._compute = self._success = np.zeros(0)
        self._sections = np.zeros((0, len(SECTIONS)))
        self._n_run = 0
        # the last second of (wait in readOnce, our compute, writeOnce), s, and the phase: told with a libfranka error
        self._recent = np.zeros((1000, 3))
        self._recent_phase = [""] * 1000
        self._n_recent = 0

    # ---------------------------------------------------------------- wire

    def _defer(self, fn, *args) -> None:
        if self._outbox_open:
            self.outbox.call(fn, *args)
        else:  # after the loop (the final status): straight out
            fn(*args)

    def event(self, kind: str, severity: str, detail: str, now: int | None = None, throttle: bool = False) -> None:
        self.endpoint.event(kind, severity, detail, now, throttle)

    def due(self, kind: str, now: int) -> bool:
        """Whether a throttled event of ``kind`` would go out now: asked before its text is made, so a cycle
        whose event the throttle would drop formats nothing."""
        if now - self._last_event.get(kind, -(10**18)) < EVENT_GAP_NS:
            return False
        self._last_event[kind] = now
        return True

    def drain(self, now: int, take: bool, late: bool = False) -> None:
        """Empty the command queue, applying what arrived when ``take``; ``late``: commands that arrived after
        the run ended count as still pending (in flight), not as lost."""
        commands = self.commands
        while not commands.empty():  # no get_nowait: its Empty exception would be an allocation every cycle
            opened = commands.get()
            if take:
                cmd, _state_seq = self.endpoint.judge(opened, now)
                if cmd is not None and self.endpoint.apply(cmd, now):
                    self.target[:] = cmd.effort
                    self.have_command = True
                    self.watch.fresh(now)
            elif late:
                self.counters.commands_pending += 1

    def close_outbox(self) -> None:
        """Send what the loop queued; from here on, puts go out at once."""
        if self._outbox_open:
            self.outbox.close()
            self._outbox_open = False
            if self.outbox.overruns:
                self.x["state_raw_overruns"] = self.outbox.overruns

    # ---------------------------------------------------------------- the loop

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
            fci = motion.stop_torque(dq, self._fci)
        self.drain(now, take=False)
        return fci

    def _hold(self, m: "_Motion", q: np.ndarray, dq: np.ndarray, t_robot: float, now: int) -> np.ndarray:
        fci = motion.hold_torque(m.q_start, q, dq, self._fci)
        self.drain(now, take=False)
        if self.node.started.is_set():
            m.phase, m.run_i = "run", 0
            self.watch.start(now)
        elif self.node.stopped.is_set() or (m.announcer is not None and not m.announcer.is_alive()):
            m.stop("no start from the runner", vocab.ABORTED, t_robot)
        return fci

    def _run(self, m: "_Motion", slot: int, q: np.ndarray, dq: np.ndarray, t_robot: float, now: int,
             fci: np.ndarray | None) -> np.ndarray | None:
        """The controller's torque in force (or a hold before its first command); None once the run stops."""
        self.drain(now, take=True)
        g = self.g
        if m.run_i % m.sub == 0 and m.run_i < m.total:  # states 0 .. n_steps - 1, as plant_sim sends
            np.add(self.guard.last, g, out=self.outbox.tau[slot])  # the torque in force, gravity included
            k = m.run_i // m.sub
            self.endpoint.sent_state(k)  # before it leaves: the answer may be back before the put returns
            self.outbox.state_seq[slot] = k  # and judged by the criteria once this cycle's torque is written
        # from the start of motion: no command taking effect within the watchdog is a stop, whatever arrived
        watch = self.watch
        if watch.overdue(now):
            stop = watch.watchdog(watch.silence_ns(now), then="damped stop, motion ends")
            self.event(stop.kind, vocab.ERROR, stop.detail, now)
            m.stop("watchdog", vocab.ABORTED, t_robot)
        elif self.node.stopped.is_set():
            m.stop("runner stop", vocab.ABORTED, t_robot)
        elif m.run_i >= m.total:
            m.stop("end of run", m.outcome, t_robot)
        else:
            m.run_i += 1
            if self.have_command:
                return np.subtract(self.target, g, out=self._fci)
            return motion.hold_torque(m.q_start, q, dq, self._fci)
        return fci

    def _judge(self, m: "_Motion", k: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, t_robot: float,
               now: int) -> None:
        """The criteria on state ``k``, after the cycle's write: their forward kinematics stay out of the time
        between readOnce and writeOnce (they were most of its p99), and a failure stops the motion from the
        next cycle on, 1 ms later."""
        self.watch.judge(k, q, dq, tau)
        failed = self.watch.criterion_stop()
        if failed is not None and m.phase == "run":  # a terminate_on_failure criterion failed: the motion stops
            self.event(failed.kind, vocab.ERROR, failed.detail, now)
            m.stop("criterion failed", vocab.ABORTED, t_robot)

    def _report_guard(self, m: "_Motion", rep, fci: np.ndarray, t_robot: float, now: int) -> None:
        """Count and report what the safety guard did this cycle; a hard joint limit stops the motion."""
        if m.phase == "run" and rep.clamped:
            self.counters.clamped_steps += 1
            if self.due(vocab.TORQUE_CLAMPED, now):
                g = self.g
                over = np.flatnonzero(np.abs(fci) > self.tau_max)
                self.event(vocab.TORQUE_CLAMPED, vocab.WARN, f"joints {over.tolist()} commanded "
                           f"{np.round(fci[over] + g[over], 2).tolist()} Nm (gravity incl.), limits "
                           f"{self.tau_max[over].tolist()} Nm", now, throttle=True)
        if rep.rate_limited:
            self.x["rate_limited_cycles"] += 1
            if m.phase == "run" and self.due(vocab.TORQUE_RATE_LIMITED, now):
                self.event(vocab.TORQUE_RATE_LIMITED, vocab.WARN, f"step above {self.guard.step_max * 1e3:.0f} Nm/s held back",
                           now, throttle=True)
        if rep.guarded:
            self.x["guard_cycles"] += 1
            if self.due(vocab.JOINT_LIMIT_GUARD, now):
                self.event(vocab.JOINT_LIMIT_GUARD, vocab.WARN, f"joints {rep.guarded} inside the {0.1:g} rad margin: "
                           "torque towards the limit withheld", now, throttle=True)
        if rep.at_hard_limit and m.phase in ("run", "move", "hold"):
            self.event(vocab.JOINT_LIMIT, vocab.ERROR, f"joints {rep.at_hard_limit} within 0.02 rad of a limit: damped stop", now)
            m.stop("joint limit", vocab.ABORTED, t_robot)

    def run(self, ctl, q_start: np.ndarray, state_fd: int | None = None) -> str:
        """One torque-control motion through move, hold, run and stop; returns the outcome.

        ``state_fd``: libfranka's UDP state socket. pylibfranka's ``readOnce`` keeps the GIL while it blocks,
        so the publisher and Zenoh threads would get it only by preempting the loop's own work; waiting
        for the state in ``poll`` first releases it for most of each 1 ms, and ``readOnce`` then returns at once.
        """
        import pylibfranka as pf

        sc = self.sc
        m = _Motion(q_start, sc.substeps, sc.n_steps * sc.substeps)
        self._make_run_arrays(m.total)
        self.cmd = cmd = pf.Torques([0.0] * self.robot.nq)
        box, g, guard, pin_model, pin_data = self.outbox, self.g, self.guard, self.pin.model, self.pin.data
        wait = _StateWait(state_fd, pin_model, pin_data)
        last_pc: float | None = None
        q = q_start  # the last state's joints, for the gravity warm-up while waiting (each cycle's row replaces it)
        gate, gated = box.gate, False
        while True:
            t_wait = time.perf_counter()
            if gated:
                gate.release()
            wait.until_state(last_pc, q)
            # never wait for the gate: the publisher holds it only for an instant; when it does, go on without
            gated = gate.acquire(False)
            st, _dur = ctl.readOnce()
            pc = time.perf_counter()
            now = time.time_ns()
            running = m.phase == "run"
            if last_pc is not None and running:
                self._periods[self._n_run] = pc - last_pc
                self._success[self._n_run] = st.control_command_success_rate
            last_pc = pc
            slot, q, dq, tau_d, t_robot = self._take_state(st, now)
            t1 = time.perf_counter()
            np.copyto(g, pin.computeGeneralizedGravity(pin_model, pin_data, q))
            t2 = time.perf_counter()
            fci, finish = self._phase(m, slot, q, dq, t_robot, now)
            t3 = time.perf_counter()
            out, rep = guard(fci, q, dq, tau_d)
            t4 = time.perf_counter()
            self._report_guard(m, rep, fci, t_robot, now)
            cmd.tau_J = out
            if finish:
                cmd.motion_finished = True
            t_write = time.perf_counter()
            if running:
                self._time_run_cycle(pc, t1, t2, t3, t4, t_write)
            ctl.writeOnce(cmd)
            # after the write: the publisher thread wakes while the loop waits in readOnce, not before the write
            k = box.state_seq[slot]
            box.commit(wake=k >= 0)
            if running and k >= 0:
                self._judge(m, int(k), q, dq, box.tau[slot], t_robot, now)
            self._remember(pc - t_wait, t_write - pc, time.perf_counter() - t_write, m.phase)
            if finish:
                if gated:
                    gate.release()
                return self._finished(m, dq, now)

    def _make_run_arrays(self, total: int) -> None:
        """Every run cycle's figures, in arrays made before the first cycle (the run has at most total + 1)."""
        self._periods, self._compute, self._success = np.zeros(total + 2), np.zeros(total + 2), np.zeros(total + 2)
        self._sections = np.zeros((total + 2, len(SECTIONS)))  # where each run cycle's compute went
        self._n_run = 0

    def _take_state(self, st, now: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, float]:
        """The robot's state into this cycle's row of the outbox (the loop computes on the row itself):
        (row, q, dq, tau_J_d, robot time s)."""
        box = self.outbox
        self.x["cycles"] += 1
        t_robot = st.time.to_sec()
        slot = box.slot()
        q, dq, tau_d = box.q[slot], box.dq[slot], box.tau_J_d[slot]
        q[:] = st.q
        dq[:] = st.dq
        tau_d[:] = st.tau_J_d
        box.stamp[slot] = now
        box.robot_t[slot] = t_robot
        box.state_seq[slot] = -1
        return slot, q, dq, tau_d, t_robot

    def _phase(self, m: "_Motion", slot: int, q: np.ndarray, dq: np.ndarray, t_robot: float,
               now: int) -> tuple[np.ndarray | None, bool]:
        """The cycle's FCI torque from the phase it is in (a phase may hand over to the next within the cycle:
        hold -> run, run -> stop), and whether the motion finishes with it."""
        fci = None
        if m.phase == "move":
            fci = self._move(m, q, dq, t_robot, now)
        elif m.phase == "hold":
            fci = self._hold(m, q, dq, t_robot, now)
        if m.phase == "run":
            fci = self._run(m, slot, q, dq, t_robot, now, fci)
        if m.phase != "stop":
            return fci, False
        self.drain(now, take=False, late=True)
        fci = motion.stop_torque(dq, self._fci)
        elapsed = t_robot - m.t_phase
        stopped = elapsed >= STOP_MIN_S and np.abs(dq, out=self._tmp).max() < motion.STOPPED_RADS
        return fci, stopped or elapsed >= STOP_MAX_S

    def _time_run_cycle(self, pc: float, t1: float, t2: float, t3: float, t4: float, t_write: float) -> None:
        i = self._n_run
        self._compute[i] = t_write - pc
        row = self._sections[i]
        row[0], row[1], row[2], row[3], row[4] = t1 - pc, t2 - t1, t3 - t2, t4 - t3, t_write - t4
        self._n_run = i + 1

    def _remember(self, wait_s: float, compute_s: float, write_s: float, phase: str) -> None:
        """The last second's cycles, told with a libfranka error (recent_timing)."""
        r = self.x["cycles"] % 1000
        recent = self._recent
        recent[r, 0], recent[r, 1], recent[r, 2] = wait_s, compute_s, write_s
        self._recent_phase[r] = phase
        self._n_recent = min(self._n_recent + 1, 1000)

    def _finished(self, m: "_Motion", dq: np.ndarray, now: int) -> str:
        self.x["stop_reason"] = m.stop_reason
        self.x["run_cycles"] = m.run_i
        self.event(vocab.MOTION_FINISHED, vocab.INFO if m.outcome == vocab.FINISHED else vocab.WARN,
                   f"{m.stop_reason}: arm stopped (max joint speed {np.max(np.abs(dq)):.3f} rad/s), "
                   "torque control ended cleanly", now)
        return m.outcome

    def recent_timing(self) -> str:
        """Where the last second went: a reflex after a stall says whose stall it was."""
        n = self._n_recent
        if not n:
            return "no cycles"
        rows = self._recent[:n] * 1e3
        w, c, wr = rows[:, 0], rows[:, 1], rows[:, 2]
        worst = int(np.argmax(w + c + wr))
        return (f"last {n} cycles: max wait for the robot's state {w.max():.1f} ms, max bridge compute "
                f"{c.max():.1f} ms, max writeOnce {wr.max():.1f} ms; worst cycle in phase {self._recent_phase[worst]}")

    def summarise(self) -> None:
        """The final status's figures beside plant_sim's counters: the loop's timing and what the robot reported."""
        self.close_outbox()
        n = self._n_run
        periods, compute, success = self._periods[:n], self._compute[:n], self._success[:n]

        def pct(xs: np.ndarray, p: float, scale: float = 1e3) -> float | None:
            return round(float(np.percentile(xs, p)) * scale, 4) if len(xs) else None

        self.x.update({"period_p50_ms": pct(periods, 50), "period_p99_ms": pct(periods, 99),
                 "period_max_ms": pct(periods, 100), "compute_p99_ms": pct(compute, 99),
                 "success_rate_min": round(float(success.min()), 4) if len(success) else None,
                 "success_rate_mean": round(float(np.mean(success)), 4) if len(success) else None,
                 "sections_us": {name: [pct(self._sections[:n, j], 50, 1e6), pct(self._sections[:n, j], 99, 1e6)]
                                 for j, name in enumerate(SECTIONS)},
                 # what the robot says it was sent (audited by the publisher thread): the proof that the guard held
                 "robot_tau_J_d_max_ratio": round(self.outbox.max_tau_d_ratio, 6),
                 "robot_tau_J_d_max_rate_nm_s": round(self.outbox.max_tau_d_rate, 3)})


def _errors(robot) -> str:
    try:
        s = robot.read_once()
        return f"current errors [{s.current_errors}], last motion errors [{s.last_motion_errors}]"
    except Exception as exc:  # the connection itself may be gone
        return f"robot state unreadable: {exc}"


def bridge_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot-ip", required=True, help="the FR3's (or franka-sim's) address")
    p.add_argument("--realtime", action="store_true", help="require a real-time kernel (libfranka kEnforce)")
    p.add_argument("--recover", action="store_true", help="run libfranka's automatic error recovery after an error")
    p.add_argument("--max-start-move", type=float, default=1.5,
                   help="refuse to move to the start pose when a joint is further than this, rad")
    p.add_argument("--connect-timeout", type=float, default=3.0, help="seconds to wait for the robot to answer")


class BridgePlant(PlantProcess):
    """The bridge's lifecycle: the robot reached and told its load, the arm near the start pose, torque control
    started (the start move and the ready inside the motion: ``Bridge.run``), the robot stopped whatever
    happened."""

    name = "fr3_bridge"

    @classmethod
    def accepts(cls, scenario: Scenario) -> None:
        # the FR3, or the FR3 with its drives measured (a robot file over fr3): the controller's model may know
        # them; the bridge's gravity is what the FCI compensates, the arm's and the file's payload (configure_load)
        if builtin_base(scenario.robot) != ROBOT or scenario.clock != Clock.REALTIME:
            raise NotMade(f"scenario {scenario.name} needs robot: fr3 (or a robot file over it) and clock: realtime "
                          f"(has {scenario.robot}, {scenario.clock}); a real arm has no lockstep")

    def configure(self) -> None:
        import pylibfranka as pf

        args = self.args
        self.robot = None
        self.bridge = bridge = Bridge(self.node, self.scenario, self.reference, args)
        self.endpoint = bridge.endpoint
        try:
            udp_before = udp_fds()
            self.robot = connect(args.robot_ip, args.realtime, args.connect_timeout)
            new_udp = udp_fds() - udp_before
            # two or none: not sure which, do not guess
            self.state_fd = next(iter(new_udp)) if len(new_udp) == 1 else None
        except RobotUnreachable as exc:
            raise NotMade(str(exc), event=vocab.ROBOT_UNREACHABLE) from None
        sc = self.scenario
        if sc.disturbances or sc.jitter != type(sc.jitter)():
            bridge.event(vocab.SCENARIO_IGNORED, vocab.WARN, "disturbances and injected jitter are plant_sim features: "
                         "a real arm gets neither from the bridge")
        try:
            configure_load(self.robot, bridge.payload)
        except (pf.CommandException, pf.NetworkException, RuntimeError) as exc:
            raise NotMade(f"robot {args.robot_ip}: setLoad refused: {exc}") from None
        q0 = np.asarray(self.robot.read_once().q)
        far = np.abs(self.reference.q[0] - q0)
        if float(far.max()) > args.max_start_move:
            raise NotMade(f"robot {args.robot_ip}: arm at {np.round(q0, 3).tolist()} is {far.max():.2f} rad from the "
                          f"start pose on joint {int(far.argmax())} (limit --max-start-move {args.max_start_move}): "
                          "move it closer first")

    def activate(self) -> None:
        if not self.args.realtime:
            print(f"fr3_bridge: {raise_priority()}", file=sys.stderr, flush=True)
        # the loop waits for the GIL whenever the publisher or a Zenoh thread holds it; a switch interval
        # (5 ms by default) bounds that wait: keep it well under a cycle
        sys.setswitchinterval(2e-4)

    def run(self) -> str:
        import pylibfranka as pf

        bridge, robot = self.bridge, self.robot
        try:
            ctl = robot.start_torque_control()
            # no collector pauses inside the loop (a gen-2 pass takes milliseconds); the loop's garbage is
            # acyclic numpy temporaries that reference counting frees anyway
            gc.collect()
            gc.disable()
            try:
                return bridge.run(ctl, np.asarray(self.reference.q[0], float), self.state_fd)
            finally:
                gc.enable()
        except (pf.ControlException, pf.CommandException, pf.NetworkException, RuntimeError) as exc:
            bridge.event(vocab.LIBFRANKA_ERROR, vocab.ERROR, f"{type(exc).__name__}: {exc}; {_errors(robot)}; "
                         f"{bridge.recent_timing()}")
            if self.args.recover:
                try:
                    robot.automatic_error_recovery()
                    bridge.event(vocab.ERROR_RECOVERY, vocab.INFO, f"automatic error recovery done; {_errors(robot)}")
                except Exception as rexc:  # recovery can fail (e.g. the stop button is pressed)
                    bridge.event(vocab.ERROR_RECOVERY, vocab.ERROR, f"automatic error recovery failed: {rexc}")
            return vocab.ABORTED

    def deactivate(self, outcome: str) -> int:
        try:  # what the robot says it held up (a state read right after setLoad may be one queued before it)
            self.bridge.x["robot_load_kg"] = round(float(self.robot.read_once().m_load), 6)
        except Exception:  # the connection itself may be gone: the summary goes without it
            pass
        self.bridge.summarise()
        return time.time_ns()

    def close(self) -> None:
        if getattr(self, "robot", None) is not None:
            try:
                self.robot.stop()
            except Exception:  # nothing running, or the connection is gone: stopping is moot
                pass
        if getattr(self, "bridge", None) is not None:
            self.bridge.close_outbox()  # what it still holds (an early refusal's event) leaves before the session closes


def main(argv: list[str] | None = None) -> int:
    return serve(BridgePlant, "python -m fr3_bridge", "FR3 bridge (pylibfranka) speaking the HIL wire.", argv,
                 bridge_arguments)
