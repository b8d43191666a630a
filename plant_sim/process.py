"""The plant process: the MuJoCo arm on the wire, in lockstep or realtime.

Both clocks share one model of the network: a state sampled at ``t`` reaches
the controller at ``t + state latency``; a command takes effect at its arrival
plus ``command latency``; states and commands are dropped with the scenario's
probabilities, and commands duplicated or held back (the newest due takes effect, never an older one). In lockstep those times are plant time and the plant waits for
each answer; in realtime they are wall time and the plant never waits.
"""

from __future__ import annotations

import os
import queue
import sys
import time
from dataclasses import dataclass

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import NOT_MADE
from harness.contract.reference import JointReference
from harness.contract.scenario import Scenario
from harness.contract.vocabulary import Clock
from harness.model.robots import load_robot
from harness.plant.lifecycle import NotMade, PlantProcess, serve
from harness.plant.watch import ArmWatch, Stop
from harness.transport.endpoint import Command, PlantEndpoint
from harness.transport.inbox import Inbox
from harness.transport.node import Node, commands_in_batches_argument
from plant_sim.jitter import JitterModel
from plant_sim.physics import ArmPhysics
from plant_sim.sensors import SensorModel

HOLD_DAMPING = 5.0  # Nm s/rad on every joint while holding after a watchdog trip or a failed criterion
HOLD_S = 0.2  # how long the damped hold is simulated before the run ends
HOLD_TORQUE = f"damped hold (torque g(q) - {HOLD_DAMPING:g} N m s/rad * dq on every joint)"  # the events' words
THEN = f"{HOLD_TORQUE}, run ends"  # what a stop does, in its event


@dataclass
class Pending:
    apply_at_ns: int
    command: Command


# what became of a command sample (Plant.accept)
SCHEDULED = "scheduled"  # usable: it takes effect when due
LOST = "lost"  # usable, but the injected link fault dropped it: the torque in force stays
REFUSED = "refused"  # authentic but unusable (undecodable, unknown state, wrong length, non-finite)
FOREIGN = "foreign"  # not authentic: as if never heard (a stranger cannot make the plant hold or move on)


@dataclass
class Answer:
    state_seq: int | None  # the state it names, when that much is known
    fate: str  # SCHEDULED, LOST, REFUSED or FOREIGN


class Plant:
    """Physics plus the bookkeeping both clocks share: pending commands, events, status."""

    def __init__(self, node: Node, scenario: Scenario, reference: JointReference, keep_refused: bool = False) -> None:
        self.node = node
        self.scenario = scenario
        self.robot = load_robot(scenario.robot)
        self.physics = ArmPhysics(self.robot, scenario.physics_rate_hz, scenario.disturbances)
        self.jitter = JitterModel(scenario.jitter, scenario.seed)
        self.sensors = SensorModel(scenario.disturbances, self.robot, scenario.seed, scenario.physics_rate_hz,
                                   self.physics.fired)
        # lockstep: the puts of applied statuses and refusals wait for the next state to be out (``flush``), so
        # they cross the wire while the controller computes, not between its command and the next state
        self._later: list[tuple] = []
        lockstep = scenario.clock == Clock.LOCKSTEP
        # lockstep with no latency injected: every command is in force at its state's instant, so the applied
        # statuses tell a controller nothing (its measured latency is 0 either way): for the log only
        # the arm's own command-to-torque delay (its robot file's dynamics block), on every command
        self.delay_ns = round(self.robot.command_delay_s * 1e9)
        no_latency = (self.jitter.state_latency.zero and self.jitter.command_latency.zero
                      and scenario.jitter.command_reorder is None and not self.delay_ns)
        self.endpoint = PlantEndpoint(node, self.robot.nq, defer=(lambda fn, *a: self._later.append((fn, a)))
                                      if lockstep else None, applied_live=not (lockstep and no_latency),
                                      keep_refused=keep_refused)
        self.counters = self.endpoint.counters
        # what the link did to commands (the endpoint counts those that came due too late: commands_stale)
        if scenario.jitter.command_duplication is not None:
            self.counters.extra["commands_duplicated"] = 0
        if scenario.jitter.command_reorder is not None:
            self.counters.extra["commands_held_back"] = 0
        self.command = np.zeros(self.robot.nq)
        self.pending: list[Pending] = []
        self._clamping = False
        self.names = self.robot.joint_names
        self.watch = ArmWatch(scenario, self.robot, reference, self.counters.extra)
        # realtime: the watchdog's fresh command is one taking effect; lockstep's is a usable answer (run_lockstep)
        self._fresh_on_apply = not lockstep
        self.stall: StallWatch | None = None  # realtime: the plant's own stalls

    def state_message(self, stamp_ns: int) -> wire.JointState:
        p = self.physics
        p.trigger()  # a condition that holds at this instant already changes what is measured at it
        if not self.sensors.faults:
            return wire.JointState(stamp_ns, self.names, p.q.copy(), p.dq.copy(), p.applied.copy())
        q, dq = self.sensors.measure(round(p.time * 1e9) / 1e9, p.q, p.dq)  # the ns clock: no 1.4999999 s
        return wire.JointState(stamp_ns, self.names, q, dq, p.applied.copy())

    def accept(self, sample, arrival_ns: int) -> Answer:
        """Vet a command sample and schedule it; says what became of it and which state it answers."""
        cmd, state_seq = self.endpoint.receive(sample, arrival_ns)
        if cmd is None:
            return Answer(state_seq, REFUSED if state_seq is not None else FOREIGN)
        if self.jitter.drop_command(round(self.physics.time * 1e9) / 1e9):
            self.counters.commands_dropped += 1
            return Answer(state_seq, LOST)
        due = arrival_ns + self.jitter.command_latency.sample_ns() + self.delay_ns
        held = self.jitter.reorder_delay_ns()
        if held:
            self.counters.extra["commands_held_back"] += 1
        self.pending.append(Pending(due + held, cmd))
        lag = self.jitter.duplicate_lag_ns()
        if lag is not None:
            self.counters.extra["commands_duplicated"] += 1
            self.pending.append(Pending(due + held + lag, cmd))
        return Answer(state_seq, SCHEDULED)

    def activate_due(self, now_ns: int) -> None:
        """Put in force the newest command whose time has come; older ones are superseded, and so is it when
        the command in force is newer or the same (a late or duplicated one): counted as stale."""
        if not self.pending or self.holding:
            return
        due = [p for p in self.pending if p.apply_at_ns <= now_ns]
        if not due:
            return
        self.pending = [p for p in self.pending if p.apply_at_ns > now_ns]
        newest = max(due, key=lambda p: (p.command.state_seq, p.command.seq)).command
        if self.endpoint.apply(newest, now_ns):  # counts itself stale when it is not newer than the one in force
            self.command[:] = newest.effort
            if self._fresh_on_apply:
                self.watch.fresh(now_ns)
        self.counters.extra["commands_stale"] += len(due) - 1  # the older ones due with it, superseded

    @property
    def holding(self) -> bool:
        """Stopped: the damped hold of stop_arm."""
        return self.physics.hold_damping is not None

    def send_state(self, msg: wire.JointState, seq: int) -> None:
        self.endpoint.sent_state(seq)  # first: the answer may be back before publish returns
        self.node.publish(wire.STATE, msg, seq=seq)
        self.flush()

    def flush(self) -> None:
        """The puts deferred in lockstep, in order."""
        while self._later:
            fn, args = self._later.pop(0)
            fn(*args)

    def judge(self, msg: wire.JointState, k: int) -> None:
        """The live criteria on state ``k`` as measured (harness.plant.watch)."""
        self.watch.judge(k, msg.position, msg.velocity, msg.effort)

    def stop_arm(self, now_ns: int, stop: Stop) -> None:
        """Damped hold from now on: a watchdog trip, a failed criterion or a stall (the run then ends, aborted)."""
        self.node.event(stop.kind, now_ns, vocab.ERROR, stop.detail)
        # the physics then holds the arm against gravity with damping, whatever the command; no command still
        # on its way takes effect (they stay counted as pending at the end)
        self.physics.hold_damping = np.full(self.robot.nq, HOLD_DAMPING)

    def physics_step(self, now_ns: int, dt_s: float | None = None, record: bool = True, n: int = 1) -> None:
        """One physics step (``dt_s``: a part of one; ``n``: that many whole ones with the same inputs, see
        ``period``); ``record``: its start is a physics tick, which the delayed sensor's history counts in."""
        if record and self.sensors.delayed:
            self.sensors.record(self.physics.q, self.physics.dq)
        t_run = round(self.physics.time * 1e9) / 1e9  # the step's start, when its onsets happen
        report = self.physics.step(self.command, dt_s, n)
        for kind in report.onsets:
            self.node.event(vocab.DISTURBANCE_ONSET, now_ns, vocab.INFO, kind)
            self.watch.monitor.onset(t_run, kind)
        if report.clamped:
            self.counters.clamped_steps += n
            if not self._clamping:  # the start of a clamping spell; throttled: a run at the limit must not flood the log
                over = np.flatnonzero(np.abs(self.command) > self.robot.tau_max)
                self.node.event(vocab.TORQUE_CLAMPED, now_ns, vocab.WARN,
                                f"joints {over.tolist()} commanded {np.round(self.command[over], 2).tolist()} Nm, "
                                f"limits {self.robot.tau_max[over].tolist()} Nm", throttle=True)
        self._clamping = report.clamped

    def period(self, t_k: int, sub: int, dt_ns: int) -> None:
        """Lockstep: the ``sub`` physics steps of the control period from ``t_k``, each command in force from
        the first step at or after it is due. The steps until the next command is due get the same inputs
        when the physics is steady (ArmPhysics.steady): then they are one MuJoCo call, a tenth of the Python."""
        j = 0
        while j < sub:
            now = t_k + j * dt_ns
            self.activate_due(now)
            n = sub - j
            if self.pending and not self.holding:  # none is due before the step at or after the first's time
                n = min(n, -(-(min(p.apply_at_ns for p in self.pending) - now) // dt_ns))
            if n > 1 and not self.sensors.delayed and self.physics.steady(n):
                self.physics_step(now, n=n)
            else:
                for i in range(n):
                    self.physics_step(now + i * dt_ns)
            j += n


def await_answer(plant: Plant, commands: Inbox, k: int, arrival_ns: int) -> str | None:
    """Lockstep: what became of state ``k``'s answer (SCHEDULED, LOST or REFUSED); None when none came within
    ``lockstep_timeout_s`` of wall time or the runner said stop (the event says which).

    A stranger's message is as if never heard; an authentic answer to an older state (a second copy) is waited
    past; an authentic one that is unusable and names ``k``, no state, or one not sent yet is ``k``'s answer,
    refused."""
    sc = plant.scenario
    deadline = time.monotonic() + sc.lockstep_timeout_s
    while True:
        if plant.node.stopped.is_set():
            return None
        sample = commands.get(deadline)
        if sample is None:
            if not plant.node.stopped.is_set():
                plant.node.event(vocab.CONTROLLER_TIMEOUT, k * sc.control_period_ns, vocab.ERROR,
                                 f"no command for state {k} within {sc.lockstep_timeout_s} s of wall time")
            return None
        # the controller computes in zero plant time: its answer arrives with the state's latency
        answer = plant.accept(sample, arrival_ns)
        if answer.state_seq == k and answer.fate != FOREIGN:
            return answer.fate
        if answer.fate == REFUSED and (answer.state_seq is None or answer.state_seq > k):
            return REFUSED


def run_lockstep(plant: Plant, commands: Inbox) -> str:
    """Plant time: each state waits for its answer. A refused answer counts as a missing one: its control
    period is stepped in the damped hold, not on the torque in force, and after ``watchdog_ms`` of plant time
    without a usable answer the arm stops (watchdog) and the run ends, the controller's failure. What the
    injected link loses (states, commands) leaves the torque in force, as on a real link."""
    sc = plant.scenario
    period, sub = sc.control_period_ns, sc.substeps
    dt_ns = period // sub
    watch = plant.watch  # fresh: the state time of the last usable answer, from the start of motion (0) on
    extra = plant.counters.extra
    for k in range(sc.n_steps):
        t_k = k * period
        if plant.node.stopped.is_set():
            return vocab.ABORTED
        fate = SCHEDULED
        if plant.jitter.drop_state(k / sc.control_rate_hz):
            plant.counters.states_dropped += 1
        else:
            arrival = t_k + plant.jitter.state_latency.sample_ns()
            msg = plant.state_message(t_k)
            plant.send_state(msg, k)
            plant.judge(msg, k)
            fate = await_answer(plant, commands, k, arrival)
            if fate is None:
                return vocab.ABORTED
        failed = watch.criterion_stop()
        if failed is not None:
            plant.stop_arm(t_k, failed)
            hold(plant, k)
            return vocab.ABORTED
        if fate != REFUSED:
            watch.fresh(t_k)
            plant.period(t_k, sub, dt_ns)
            continue
        extra["periods_held"] = extra.get("periods_held", 0) + 1
        if watch.overdue(t_k + period):  # the period ahead would be one of silence too many
            plant.stop_arm(t_k, watch.watchdog(watch.silence_ns(t_k), what="no usable command", clock=" of plant time",
                                               why="; the answers were refused", then=THEN))
            hold(plant, k)
            return vocab.ABORTED
        plant.node.event(vocab.ANSWER_REFUSED, t_k, vocab.WARN, f"state {k}'s answer was refused: its control period "
                         f"in the {HOLD_TORQUE}", throttle=True)
        plant.physics.hold_damping = np.full(plant.robot.nq, HOLD_DAMPING)
        plant.period(t_k, sub, dt_ns)
        plant.physics.hold_damping = None
    return vocab.FINISHED


def hold(plant: Plant, k: int) -> None:
    """Lockstep: the stop after state ``k`` failed a criterion, HOLD_S of it, its states sent (the log shows
    the arm stopping, as in realtime) and no answer awaited."""
    sc = plant.scenario
    dt_ns = sc.control_period_ns // sc.substeps
    for m in range(k + 1, min(k + 1 + round(HOLD_S * sc.control_rate_hz), sc.n_steps)):
        t_m = m * sc.control_period_ns
        for j in range(sc.substeps):
            plant.physics_step(t_m - sc.control_period_ns + j * dt_ns)
        if plant.jitter.drop_state(m / sc.control_rate_hz):
            plant.counters.states_dropped += 1
        else:
            plant.send_state(plant.state_message(t_m), m)


MIN_SPLIT_NS = 1_000  # a command due this close to a tick's start takes effect at it
STALL_TICKS = 5  # realtime: a loop iteration later than this many physics ticks is the plant's own stall
# realtime: the loop wakes this long before a state's tick and waits for it awake, capped at a twentieth of
# the control period. time.sleep overshoots by 0.1-0.2 ms here and a core woken from idle runs the publish
# cold; awake for 0.25 ms per state (2.5 % of a core at 100 Hz) the state leaves on its tick (bench/loop.md)
SPIN_BEFORE_STATE_NS = 250_000


def integrate(plant: Plant, start_ns: int, end_ns: int) -> None:
    """The physics of [start, end), one tick, each command in force from the instant it is due.

    Realtime: the tick is integrated once it has passed on the wall clock, so every command that arrived in
    it is known; the step is split where one takes effect (not held to the next tick: the plant adds no
    latency of its own, docs/faults.md)."""
    plant.activate_due(start_ns)
    t = start_ns
    if plant.pending and not plant.holding:
        for at in sorted(p.apply_at_ns for p in plant.pending if t + MIN_SPLIT_NS <= p.apply_at_ns < end_ns):
            if at - t < MIN_SPLIT_NS:
                continue
            plant.physics_step(t, (at - t) / 1e9, record=t == start_ns)
            t = at
            plant.activate_due(t)
    plant.physics_step(t, None if t == start_ns else (end_ns - t) / 1e9, record=t == start_ns)


class StallWatch:
    """Realtime: the plant's own loop behind the wall clock by more than STALL_TICKS ticks (descheduled,
    paused, the machine overloaded). While it is behind, its states leave late and the commands answering them
    take effect late through no fault of the controller: the watchdog does not count, and the latency rule
    leaves out the answers to the states sent in the stall (``plant_stall_windows_ns`` in the final status:
    [first, last] state stamps, ns). A stall longer than the watchdog is the harness's failure: the arm
    could not be watched for that long, so the run stops (``exceeded``) and the plant exits NOT_MADE."""

    MAX_WINDOWS = 100  # the final status stays small on a machine that stalls all the time

    def __init__(self, threshold_ns: int, limit_ns: int, extra: dict) -> None:
        self.threshold_ns, self.limit_ns, self.extra = threshold_ns, limit_ns, extra
        self.since: int | None = None  # the tick the loop was last on time at, while it is behind
        self.ended_tick = 0  # the tick at which the last stall ended: the watchdog counts from here at the earliest
        self.exceeded: float | None = None  # ms: the stall that ended the run

    def update(self, now: int, t_tick: int) -> float | None:
        """The loop is at tick ``t_tick`` (its wall-clock due time) at wall time ``now``; returns a stall's
        length, ms, when it has just ended."""
        behind = now - t_tick
        if behind > self.threshold_ns:
            if self.since is None:
                self.since = t_tick
            length = now - self.since
            if length > self.limit_ns and self.exceeded is None:
                self.exceeded = length / 1e6
                self.extra["plant_stalled_ms"] = round(length / 1e6, 3)
            return None
        if self.since is None:
            return None
        # back on time: the stall's excuse ends here
        x = self.extra
        length_ms = (now - self.since) / 1e6
        x["plant_stalls"] = x.get("plant_stalls", 0) + 1
        x["plant_stall_max_ms"] = round(max(x.get("plant_stall_max_ms", 0.0), length_ms), 3)
        windows = x.setdefault("plant_stall_windows_ns", [])
        if len(windows) < self.MAX_WINDOWS:
            windows.append([self.since, t_tick])
        self.since, self.ended_tick = None, t_tick
        return length_ms

    @property
    def stalled(self) -> bool:
        return self.since is not None


@dataclass
class _Realtime:
    """Where a realtime run is: what its phases hand each other."""

    t0: int  # wall time of the first tick
    dt_ns: int
    sub: int
    stall: StallWatch
    outbox: list  # (due, seq, message): states in flight
    hold_until: int | None = None  # stopped: the damped hold lasts until then
    outcome: str = vocab.FINISHED


def run_realtime(plant: Plant, commands: queue.SimpleQueue) -> str:
    """Wall time: the plant never waits. The watchdog counts on the arm's clock (the ticks) from the start of
    motion: no command in force for ``watchdog_ms`` since the last one took effect (or since the start, or the
    end of a stall of the plant's own) stops the arm in the damped hold, whatever arrived (refused, dropped or
    overtaken commands leave the arm as uncontrolled as none)."""
    sc = plant.scenario
    sub = sc.substeps
    dt_ns = sc.control_period_ns // sub
    rt = _Realtime(time.time_ns(), dt_ns, sub, StallWatch(STALL_TICKS * dt_ns, plant.watch.limit_ns,
                                                         plant.counters.extra), [])
    plant.stall = rt.stall
    plant.watch.start(rt.t0)
    total = sc.n_steps * sub
    spin_ns = min(SPIN_BEFORE_STATE_NS, sc.control_period_ns // 20)
    i = 0  # the tick whose start it is: ticks before it are integrated, the state at its start is sampled
    while i < total:
        now = time.time_ns()
        t_sim = rt.t0 + i * dt_ns
        _note_stall(plant, rt, now, t_sim)
        if plant.node.stopped.is_set() and rt.hold_until is None:
            return vocab.ABORTED
        _take_commands(plant, commands, rt.hold_until is None)
        if i > 0:
            integrate(plant, t_sim - dt_ns, t_sim)
        _sample_and_send(plant, rt, i, now, t_sim)
        if rt.hold_until is None:
            _watch(plant, rt, now, t_sim)
        elif now >= rt.hold_until:
            break
        i += 1
        _pace(rt.t0 + i * dt_ns, i % sub == 0, spin_ns)
    if i >= total:  # ran to the end: the last tick too, as many steps as lockstep takes
        integrate(plant, rt.t0 + (total - 1) * dt_ns, rt.t0 + total * dt_ns)
    return rt.outcome


def _note_stall(plant: Plant, rt: _Realtime, now: int, t_sim: int) -> None:
    """The plant's own loop behind the wall clock: a stall that has just ended excuses the silence before it."""
    stalled_ms = rt.stall.update(now, t_sim)
    if stalled_ms is None:
        return
    plant.watch.excuse(rt.stall.ended_tick)
    if rt.hold_until is None:
        plant.node.event(vocab.PLANT_STALL, now, vocab.WARN, f"plant stalled {stalled_ms:.1f} ms (its own loop; "
                         f"the watchdog and the latency rule excuse it)", throttle=True)


def _take_commands(plant: Plant, commands: queue.SimpleQueue, take: bool) -> None:
    """Every command sample that arrived, vetted and scheduled (``take``) or, once stopped, dropped."""
    while True:
        try:
            arrived, sample = commands.get_nowait()
        except queue.Empty:
            return
        if take:
            plant.accept(sample, arrived)


def _sample_and_send(plant: Plant, rt: _Realtime, i: int, now: int, t_sim: int) -> None:
    """Tick ``i``: the state sampled at a control step's tick, and the states whose injected latency has passed
    sent; the live criteria judged after the put, so their verdict is not on the state's way out."""
    sampled: wire.JointState | None = None
    if i % rt.sub == 0:
        k = i // rt.sub
        if plant.jitter.drop_state(k / plant.scenario.control_rate_hz):
            plant.counters.states_dropped += 1
        else:
            sampled = plant.state_message(t_sim)
            rt.outbox.append((t_sim + plant.jitter.state_latency.sample_ns(), k, sampled))
    if rt.outbox:
        for item in [o for o in rt.outbox if o[0] <= now]:
            plant.send_state(item[2], item[1])
            rt.outbox.remove(item)
    if sampled is not None:
        plant.judge(sampled, i // rt.sub)


def _watch(plant: Plant, rt: _Realtime, now: int, t_sim: int) -> None:
    """Stop the arm when it went unwatched (a stall longer than the watchdog), uncontrolled (the watchdog) or
    failed a criterion: the damped hold for HOLD_S, then the run ends, aborted."""
    watch, stall = plant.watch, rt.stall
    if stall.exceeded is not None:
        stop: Stop | None = Stop(vocab.PLANT_STALL, f"plant stalled {stall.exceeded:.0f} ms (its own loop, longer than "
                                 f"the watchdog's {watch.limit_ns / 1e6:.0f} ms: the arm went unwatched): {THEN}")
    elif watch.overdue(t_sim) and not stall.stalled:
        what = "no command took effect since the start" if watch.fresh_ns is None else "no fresh command"
        stop = watch.watchdog(watch.silence_ns(t_sim), what=what, then=THEN)
    else:
        stop = watch.criterion_stop()
    if stop is not None:
        plant.stop_arm(now, stop)
        rt.hold_until = now + int(HOLD_S * 1e9)
        rt.outcome = vocab.ABORTED


def _pace(due: int, state_tick: bool, spin_ns: int) -> None:
    """Wait for the next tick's due time: before a state's tick, sleep and then wait the last ``spin_ns`` awake."""
    lag = due - time.time_ns()
    if state_tick and spin_ns:
        if lag > spin_ns:
            time.sleep((lag - spin_ns) / 1e9)
        while time.time_ns() < due:
            os.sched_yield()  # lets go of the GIL: a command arriving now is taken up (and stamped) at once
    elif lag > 0:
        time.sleep(lag / 1e9)


class SimPlant(PlantProcess):
    """plant_sim's lifecycle: ``Plant`` made and at the start pose, then the runner's start, then either clock."""

    name = "plant"

    def configure(self) -> None:
        sc, ref = self.scenario, self.reference
        self.plant = plant = Plant(self.node, sc, ref, keep_refused=self.args.commands_in_batches)
        self.endpoint = plant.endpoint
        if sc.initial is not None:
            # a given start state (e.g. passive data from random states) overrides the reference's first sample
            q0 = sc.initial.q
            plant.physics.reset(q0, sc.initial.dq if sc.initial.dq is not None else [0.0] * len(q0))
        else:
            plant.physics.reset(ref.q[0], ref.dq[0])
        # before the first command the arm holds itself, as a real arm's brakes-off idle would
        plant.command[:] = plant.physics.gravity()
        if sc.records_in_batches:
            self.node.record_in_batches()  # the recorder takes the states from batches: each crosses the wire once
        self.commands: Inbox | queue.SimpleQueue
        if sc.clock == Clock.LOCKSTEP:
            self.commands = self.node.inbox(wire.COMMAND)  # the loop waits for each answer: it receives it itself
        else:
            # stamped on arrival, not at the next 1 kHz tick, so the injected latency starts from the real arrival
            self.commands = queue.SimpleQueue()
            self.node.subscribe(wire.COMMAND, lambda s: self.commands.put((time.time_ns(), s)))

    def activate(self) -> None:
        if not self.node.announce_and_wait(self.args.start_timeout):
            raise NotMade(self.node.stop_reason or "no start from the runner in time", detail="no start")

    def run(self) -> str:
        return (run_lockstep if self.scenario.clock == Clock.LOCKSTEP else run_realtime)(self.plant, self.commands)

    def deactivate(self, outcome: str) -> int:
        plant = self.plant
        stamp = int(plant.physics.time * 1e9) if self.scenario.clock == Clock.LOCKSTEP else time.time_ns()
        plant.flush()
        commands = self.commands
        unread = commands.qsize() if isinstance(commands, queue.SimpleQueue) else commands.unread()
        plant.counters.commands_pending = len(plant.pending) + unread
        return stamp

    def exit_status(self, outcome: str) -> int:
        stall = self.plant.stall
        if stall is not None and stall.exceeded is not None:
            # the harness's failure, not the controller's: the runner reports this line and the run is an error
            print(f"plant: stalled {stall.exceeded:.0f} ms, longer than the watchdog "
                  f"({self.scenario.watchdog_limit_ms:g} ms): the run's timing is not valid; the arm was stopped",
                  file=sys.stderr)
            return NOT_MADE
        return super().exit_status(outcome)


def main(argv: list[str] | None = None) -> int:
    return serve(SimPlant, "python -m plant_sim", "MuJoCo plant emulator speaking the HIL wire.", argv,
                 commands_in_batches_argument)
