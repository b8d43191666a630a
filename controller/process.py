"""The controller process: answers every state with a command and the reference it used.

It knows nothing of the plant behind the wire: the MuJoCo emulator and the FR3
bridge look the same from here.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time

from harness import wire
from harness.node import Node, add_node_arguments
from harness.reference_file import load_reference
from harness.robots import load_robot
from harness.scenario import ScenarioError, load_scenario
from controller.kinds import make_controller


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m controller", description="Controller process speaking the HIL wire.")
    add_node_arguments(p)
    args = p.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    robot = load_robot(scenario.robot)
    ref = load_reference(args.reference, scenario)
    ctrl = make_controller(scenario.controller, robot, dt=1.0 / scenario.control_rate_hz, seed=scenario.seed)
    last = len(ref.t) - 1
    node = Node("controller", args.ns, args.port, args.zenoh_config, args.listen_port, tuple(args.connect_port))
    try:
        states = node.subscribe(wire.STATE)
        if not node.announce_and_wait(args.start_timeout):
            print("controller: no start from the runner in time", file=sys.stderr)
            return 3
        while not node.stopped.is_set():
            try:
                sample = states.get(timeout=0.05)
            except queue.Empty:
                continue
            seq = wire.seq_from_attachment(sample.attachment.to_bytes() if sample.attachment is not None else None)
            st = wire.JointState.decode(sample.payload.to_bytes())
            k = min(seq, last)  # state k is sampled at the k-th control instant in both clocks
            tau = ctrl.step(st.position, st.velocity, ref.q[k], ref.dq[k], ref.ddq[k])
            # lockstep stamps are plant time, so the answer carries the state's stamp; realtime uses the wall clock
            stamp = st.stamp_ns if scenario.clock == "lockstep" else time.time_ns()
            node.publish(wire.COMMAND, wire.TorqueCommand(stamp, seq, tau))
            node.publish(wire.REFERENCE, wire.Reference(st.stamp_ns, seq, ref.q[k], ref.dq[k], ref.ddq[k], ref.ee[k]))
        return 0
    finally:
        node.close()
