"""The controller process: answers every state with a command and the reference it used.

It knows nothing of the plant behind the wire: the MuJoCo emulator and the FR3
bridge look the same from here.
"""

from __future__ import annotations

import sys
import threading
import time

from controller.base import Controller
from controller.blocks.latency import LatencyMeter
from controller.factory import make_controller
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import NOT_MADE
from harness.contract.reference import JointReference
from harness.contract.vocabulary import Clock
from harness.model.reference import load_reference
from harness.model.robots import load_robot
from harness.transport.node import Node, commands_in_batches_argument, parse_node_command


def respond(ctrl: Controller, ref: JointReference, seq: int, st: wire.JointState, stamp_ns: int | None,
            plan_delay_s: float | None = None) -> tuple[wire.TorqueCommand, wire.Reference, wire.Estimate | None]:
    """The answer to state number ``seq``: the command, the reference it tracked, the controller's internals.

    ``stamp_ns`` None stamps the command with the state's own stamp (lockstep:
    the controller computes in zero plant time), else with the given wall time.
    ``plan_delay_s``: the measured latency, handed to a controller that plans for it (``latency_aware``
    true: its ``plan_delay_s`` is set before the step); None leaves the controller's own.
    """
    k = min(seq, len(ref.t) - 1)  # state k is sampled at the k-th control instant in both clocks
    if plan_delay_s is not None and ctrl.latency_aware:
        ctrl.plan_delay_s = plan_delay_s
    tau = ctrl.step(st.position, st.velocity, ref.q[k], ref.dq[k], ref.ddq[k], k=k)
    stamp = st.stamp_ns if stamp_ns is None else stamp_ns
    info = ctrl.info
    estimate = None if info is None else wire.Estimate(stamp, seq, info.disturbance, info.predicted_state,
                                                       info.solve_time_s, info.solver_status,
                                                       plan_delay_s=ctrl.plan_delay_s)
    return (wire.TorqueCommand(stamp, seq, tau),
            wire.Reference(st.stamp_ns, seq, ref.q[k], ref.dq[k], ref.ddq[k], ref.ee[k]), estimate)


def main(argv: list[str] | None = None) -> int:
    args, scenario = parse_node_command("python -m controller", "Controller process speaking the HIL wire.", argv,
                                        commands_in_batches_argument, robots=load_robot)
    robot = load_robot(scenario.robot)
    ref = load_reference(args.reference, scenario)
    ctrl = make_controller(scenario.controller, robot, dt=1.0 / scenario.control_rate_hz, seed=scenario.seed, ref=ref)
    node = Node(vocab.CONTROLLER, args.ns, args.port, args.zenoh_config, args.listen_port, tuple(args.connect_port),
                key=args.run_key)
    lockstep = scenario.clock == Clock.LOCKSTEP
    if scenario.records_in_batches:
        node.record_in_batches(wire.lockstep_heard_live(args.commands_in_batches))
    # held while a state is answered: the session must not close between the command and its reference
    # (the plant may finish as soon as the last command arrives, and the stop follows at once)
    answering = threading.Lock()

    def on_state(sample) -> None:
        with answering:
            answer(sample)

    def answer(sample) -> None:
        # answered on Zenoh's thread: a hand-off to another thread costs more than the step itself.
        # No check for the runner's start here: the plant's first state can overtake the start on its way to us.
        got = node.verified(sample)
        if got is None:
            node.event(vocab.STATE_UNAUTHENTICATED, time.time_ns(), vocab.ERROR,
                       f"ignored a state on {sample.key_expr} without this run's MAC: not from the run's plant",
                       throttle=True)
            return
        seq, payload = got
        try:
            st = wire.JointState.decode(payload)
        except wire.WireError as exc:
            node.event(vocab.STATE_REJECTED, time.time_ns(), vocab.WARN, str(exc), throttle=True)
            return
        meter.answered(seq, st.stamp_ns)
        command, reference, estimate = respond(ctrl, ref, seq, st, None if lockstep else time.time_ns(),
                                               meter.estimate_s)
        node.publish(wire.COMMAND, command)
        # for the log only: in lockstep they travel in the node's batches of records, not one delivery each
        node.publish(wire.REFERENCE, reference, record_only=True)
        if estimate is not None:
            node.publish(wire.ESTIMATE, estimate, record_only=True)
        events = ctrl.events
        while events:
            kind, severity, detail = events.pop(0)
            node.event(kind, command.stamp_ns, severity, detail)

    meter = LatencyMeter()
    node.on_applied = lambda s: meter.applied(s.applied_state_seq, s.applied_at_ns)
    try:
        node.subscribe(wire.STATE, on_state)
        if not node.announce_and_wait(args.start_timeout):
            print(f"controller: {node.stop_reason or 'no start from the runner in time'}", file=sys.stderr)
            return NOT_MADE
        node.stopped.wait()
        return 0
    finally:
        with answering:  # the answer in progress leaves whole
            node.close()


def recompute_commands(scenario, robot, ref):
    """The controller as this process builds it, as an answer function for ``hil audit``:
    (seq, state, plan delay the log says the step used) -> torque."""
    ctrl = make_controller(scenario.controller, robot, dt=1.0 / scenario.control_rate_hz, seed=scenario.seed, ref=ref)
    return lambda seq, st, plan_delay_s=None: respond(ctrl, ref, seq, st, None, plan_delay_s)[0].effort
