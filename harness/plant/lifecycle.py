"""One lifecycle for every plant process, as ros2_control's hardware interfaces have one: a plant is a class
with these hooks, and ``serve`` is every plant's ``main``.

  configure   the plant made: the arm loaded (or reached), what it refuses refused (``NotMade``)
  activate    ready for motion: plant_sim waits for the runner's start; the bridge starts torque control
              (its start move and its ready come inside the motion, since a real arm must be held meanwhile)
  run         the motion on the wire: states out, commands in, the ``ArmWatch`` asked; returns the outcome
  deactivate  the arm at rest; what the final status carries is gathered
  close       whatever the plant holds released (always, after a failure too)

``serve`` parses the command line, makes the node, drives the hooks, sends the final status (the endpoint's
counters, ``finished`` or ``aborted``), lets it leave, and maps the end to an exit status: 0 the scenario ran,
1 it was stopped (the controller's failure), NOT_MADE when the plant refused or could not keep the run valid.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

from harness.contract import vocabulary as vocab
from harness.contract.errors import NOT_MADE
from harness.contract.reference import JointReference
from harness.contract.scenario import Scenario
from harness.model.reference import load_reference
from harness.model.robots import load_robot
from harness.transport.endpoint import PlantEndpoint
from harness.transport.node import Node, parse_node_command

LINGER_S = 0.05  # after the final status: how long its samples get to leave before the session closes


class NotMade(Exception):
    """The plant cannot make the run (or keep it valid): ``message`` goes to stderr with the plant's name,
    ``detail`` (default the message) into its aborted status, and ``event`` (a kind), when given, is said first."""

    def __init__(self, message: str, *, detail: str | None = None, event: str | None = None) -> None:
        super().__init__(message)
        self.detail = message if detail is None else detail
        self.event = event


class PlantProcess:
    """The hooks ``serve`` drives; ``endpoint`` is the plant's side of the wire (its counters go into the final
    status)."""

    name = "plant"  # how it signs its lines on stderr
    endpoint: PlantEndpoint

    @classmethod
    def accepts(cls, scenario: Scenario) -> None:
        """Raise NotMade for a scenario this plant cannot run at all, before anything is opened."""

    def __init__(self, node: Node, scenario: Scenario, reference: JointReference, args: argparse.Namespace) -> None:
        self.node, self.scenario, self.reference, self.args = node, scenario, reference, args

    def configure(self) -> None:
        raise NotImplementedError

    def activate(self) -> None:
        raise NotImplementedError

    def run(self) -> str:
        raise NotImplementedError

    def deactivate(self, outcome: str) -> int:
        """Gather the final status's figures; returns its stamp, ns (the plant's clock)."""
        return time.time_ns()

    def close(self) -> None:
        """Release what the plant holds; called once whatever happened."""

    def exit_status(self, outcome: str) -> int:
        return 0 if outcome == vocab.FINISHED else 1


def serve(plant: type[PlantProcess], prog: str, description: str, argv: list[str] | None = None,
          arguments: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """A plant process from its command line to its exit status (``arguments`` adds the plant's own options)."""
    args, scenario = parse_node_command(prog, description, argv, arguments, robots=load_robot,
                                        resolve_controller=False)
    try:
        plant.accepts(scenario)
    except NotMade as exc:
        print(f"{plant.name}: {exc}", file=sys.stderr)
        return NOT_MADE
    reference = load_reference(args.reference, scenario)
    node = Node(vocab.PLANT, args.ns, args.port, args.zenoh_config, args.listen_port, tuple(args.connect_port),
                key=args.run_key)
    made: PlantProcess | None = None
    try:
        made = plant(node, scenario, reference, args)
        try:
            made.configure()
            made.activate()
        except NotMade as exc:
            print(f"{plant.name}: {exc}", file=sys.stderr)
            if exc.event is not None:
                node.event(exc.event, time.time_ns(), vocab.ERROR, str(exc))
            node.status(vocab.ABORTED, detail=exc.detail)
            return NOT_MADE
        outcome = made.run()
        made.endpoint.finish(outcome, made.deactivate(outcome))
        time.sleep(LINGER_S)
        return made.exit_status(outcome)
    finally:
        if made is not None:
            made.close()
        node.close()
