"""franka-sim (the protocol-level FR3 emulator) on loopback, offline.

Run with the emulator's own interpreter, not the project's: franka-sim pins
numpy 1.26.4 and mujoco<3.3, which clash with ours, so it lives in
``.venv-franka-sim`` (``make fr3-emulator-env``). For that reason this file
imports nothing of the project and is run as a script:

    .venv-franka-sim/bin/python fr3_bridge/emulator.py build-mjcf --out .venv-franka-sim/fr3_emulator.xml
    .venv-franka-sim/bin/python fr3_bridge/emulator.py serve [--host 127.0.0.1] [--mjcf PATH]

Why a launcher of our own: franka-sim's stock CLI binds 0.0.0.0 and, offline,
tries to download an FR3 MJCF. Here the server binds the host we name
(loopback by default) and loads a local MJCF built from the URDF franka-sim
ships. ``--host`` may be any 127.x.y.z address: the FCI port (1337) is fixed
by libfranka, so tests run each emulator on its own loopback address.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

# The emulator's internal idle hold (a joint servo) diverges on the bare URDF
# inertias of the wrist; rotor inertia and viscous damping like the real drive's
# keep it stable (measured: no armature -> the idle hold blows up).
ARMATURE = 0.3  # kg m^2, every joint
DAMPING = 5.0  # Nm s/rad, every joint
DEFAULT_MJCF = Path(__file__).resolve().parents[1] / ".venv-franka-sim" / "fr3_emulator.xml"


def shipped_urdf() -> Path:
    import franka_sim

    return Path(franka_sim.__file__).resolve().parent / "models" / "fr3.urdf"


FLANGE_IN_LINK7 = (0.0, 0.0, 0.107)  # m: the URDF's joint8 (fixed), which MuJoCo fuses into link7
PAYLOAD_NUMERIC = "hil_payload"  # custom numeric: [mass, position in link7's frame] of the payload fused into link7
PAYLOAD_RADIUS_M = 0.01  # the payload is a small solid sphere: a point mass for what a calibration fits


def build_mjcf(urdf: Path, out: Path, armature: float = ARMATURE, damping: float = DAMPING, frictionloss: float = 0.0,
               payload_mass: float = 0.0, payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Path:
    """The shipped FR3 URDF without meshes (not shipped), as MJCF with armature, damping and Coulomb friction on
    every joint, and a payload at the flange (``payload_com`` in the flange's frame): an arm whose truth a
    calibration can be checked against. The launcher's emulator compensates the weight of the links and of
    the load a client configures, not the payload's own (``compensate_the_configured_load``)."""
    import mujoco

    tree = ET.parse(urdf)
    root = tree.getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    with tempfile.TemporaryDirectory() as tmp:
        stripped = Path(tmp) / "fr3_stripped.urdf"
        tree.write(stripped)
        spec = mujoco.MjSpec.from_file(str(stripped))
    for joint in spec.joints:
        joint.armature = armature
        joint.damping = damping
        joint.frictionloss = frictionloss
    if payload_mass > 0:
        link7 = next(b for b in spec.bodies if b.name == "link7")
        inertia = 0.4 * payload_mass * PAYLOAD_RADIUS_M ** 2
        body = link7.add_body()  # franka-sim's mujoco (3.2) takes no keyword arguments here
        body.name = "payload"
        body.pos = [a + b for a, b in zip(FLANGE_IN_LINK7, payload_com)]
        body.mass, body.ipos, body.inertia, body.explicitinertial = payload_mass, [0.0, 0.0, 0.0], [inertia] * 3, True
        # MuJoCo fuses the payload into link7 (a body without a joint): what it was is kept for the launcher,
        # which lets its weight act (compensate_the_configured_load)
        numeric = spec.add_numeric()
        numeric.name = PAYLOAD_NUMERIC
        numeric.data = [payload_mass, *body.pos]
    spec.compile()  # fail here, with MuJoCo's message, rather than inside the server
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(spec.to_xml())
    return out


def _exit_with_parent() -> None:
    """A test or bench that dies without stopping us must not leave an arm running: follow the parent."""
    import threading
    import time

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, daemon=True).start()


def step_with_the_stream() -> None:
    """Step franka-sim's physics once per state it sends, as a real FR3's states are its controller's clock.

    franka-sim paces its physics loop and its state stream as two loops of their own, each to 1 kHz of wall
    time. They do not keep together: measured here, the stream sent 876 states a second while the physics
    took 1000 steps, so 21 % of consecutive states were two physics steps apart and 1 % none, and a state's
    time (its message id, which libfranka reads as the robot's time) ran 14 % slower than the arm it
    describes. A real FR3's state time is the clock its joints move on; a calibration fitted on the stock
    emulator measures the stream's pacing as if it were the arm (rotor inertia came out 13-47 % low).

    So: while a client's state stream runs, each state it takes from the physics first steps the physics
    once under the latest command (and publishes the result), in the stream's thread; franka-sim's own
    loop steps the arm only while no stream runs (before a client connects, after it leaves), so its idle
    hold still catches an arm a client left moving. The emulator then runs as fast as its stream, one
    physics step per state; the command answering state k acts from state k + 2 on (it arrives after the
    step that state k + 1 is made of), a fixed 1 ms command-to-torque delay.
    """
    import threading
    import time

    import mujoco
    from franka_sim.mujoco_franka_sim import MujocoFrankaSim
    from franka_sim.server.state_stream import StateStreamMixin

    lock = threading.Lock()
    streams = [0]  # state streams running (one per connected client)
    here = threading.local()

    def one_step(sim: MujocoFrankaSim) -> None:
        sim._apply_control()
        mujoco.mj_step(sim.model, sim.data)
        sim._read_and_publish_state()

    transmit = StateStreamMixin.start_robot_state_transmission

    def start_robot_state_transmission(self, *args, **kwargs):
        with lock:
            streams[0] += 1
        here.stream = True
        try:
            return transmit(self, *args, **kwargs)
        finally:
            here.stream = False
            with lock:
                streams[0] -= 1

    snapshot = MujocoFrankaSim.get_robot_state

    def get_robot_state(self):
        if getattr(here, "stream", False):  # the stream's own read, once per state: the motion's other reads see it
            with lock:
                one_step(self)
        return snapshot(self)

    def run_simulation(self) -> None:
        next_step = time.perf_counter()
        while self.running:
            with lock:
                if streams[0] == 0:
                    one_step(self)
            next_step += self.dt
            now = time.perf_counter()
            if next_step > now:
                time.sleep(next_step - now)
            elif now - next_step > self.dt:
                next_step = now

    StateStreamMixin.start_robot_state_transmission = start_robot_state_transmission
    MujocoFrankaSim.get_robot_state = get_robot_state
    MujocoFrankaSim.run_simulation = run_simulation


def compensate_the_configured_load() -> None:
    """Cancel a payload's weight only as far as the client configured it (libfranka's ``setLoad``), as the FCI does.

    franka-sim cancels the weight of every body of its model (MuJoCo ``gravcomp``), a payload's included,
    whatever load the client set. A real FR3 compensates its links and the load it was told of (in Desk, or
    with ``setLoad`` as the bridge does from the robot file): an arm carrying a payload nobody configured
    feels its weight at the joints. So every step adds the payload's weight (``build_mjcf`` fuses it into
    link7 and notes it in a custom numeric) and takes off the configured load's (its mass at its centre in
    the flange's frame), as joint torques.
    """
    import mujoco
    import numpy as np
    from franka_sim.mujoco_franka_sim import MujocoFrankaSim
    from franka_sim.server.set_commands import SetCommandsMixin

    load = {"mass": 0.0, "at": np.zeros(3)}  # the configured load, its centre in link7's frame
    handle = SetCommandsMixin.handle_set_load_command

    def handle_set_load_command(self, client_socket, header, payload):
        handle(self, client_socket, header, payload)
        state = self.robot_state.state
        load["mass"] = float(state["m_load"])
        load["at"] = np.asarray(FLANGE_IN_LINK7) + np.asarray(state["F_x_Cload"], float)

    initialize = MujocoFrankaSim.initialize_simulation

    def initialize_simulation(self) -> None:
        initialize(self)
        m = self.model
        self._link7 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "link7")
        self._jacp = np.zeros((3, m.nv))
        self._payload = (0.0, np.zeros(3))
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, PAYLOAD_NUMERIC)
        if i >= 0:
            data = m.numeric_data[m.numeric_adr[i]:m.numeric_adr[i] + m.numeric_size[i]]
            self._payload = (float(data[0]), np.array(data[1:4], float))

    def weight_torque(self, mass: float, at: np.ndarray) -> np.ndarray:
        """The joint torques of ``mass``'s weight at ``at`` (link7's frame): J^T m g."""
        m, d = self.model, self.data
        point = d.xpos[self._link7] + d.xmat[self._link7].reshape(3, 3) @ at
        mujoco.mj_jac(m, d, self._jacp, None, point, self._link7)
        return mass * (self._jacp[:, self.arm_dofs_idx].T @ m.opt.gravity)

    apply = MujocoFrankaSim._apply_control

    def _apply_control(self) -> None:
        apply(self)
        mass, at = getattr(self, "_payload", (0.0, None))  # none yet while franka-sim settles its initial pose
        if (mass <= 0.0 and load["mass"] <= 0.0) or self._link7 < 0:
            return
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        arm = self.arm_dofs_idx
        # gravcomp holds link7 up payload and all: the payload weighs again, the configured load is held
        if mass > 0.0:
            self.data.qfrc_applied[arm] += weight_torque(self, mass, at)
        if load["mass"] > 0.0:
            self.data.qfrc_applied[arm] -= weight_torque(self, load["mass"], load["at"])

    SetCommandsMixin.handle_set_load_command = handle_set_load_command
    MujocoFrankaSim.initialize_simulation = initialize_simulation
    MujocoFrankaSim._apply_control = _apply_control


def serve(host: str, mjcf: Path, comm_constraints: bool, physics: str = "stream") -> int:
    if not mjcf.is_file():
        print(f"emulator: no FR3 MJCF at {mjcf}; run `make fr3-emulator-env` (or build-mjcf) first", file=sys.stderr)
        return 2
    os.environ["FR3_MJCF"] = str(mjcf)  # read when the physics backend is built, inside the constructor
    try:
        # a real arm's controller has a machine of its own; on a shared one the Python physics loop is
        # starved first, so it gets the priority the bridge takes too (threads started later inherit it)
        os.nice(-10)
    except OSError:
        pass
    # its physics loop and its UDP receive thread share one GIL; with the default 5 ms switch interval a
    # command that arrived in time can wait several cycles to be read and count as lost
    sys.setswitchinterval(2e-4)
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from franka_sim.franka_sim_server import FrankaSimServer

    compensate_the_configured_load()
    if physics == "stream":
        step_with_the_stream()

    # SIGTERM (a test stopping us by PID) takes the same orderly path as Ctrl-C
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    server = FrankaSimServer(host=host, enable_gripper=False, enforce_comm_constraints=comm_constraints)
    print(f"emulator: franka-sim listening on {host}:1337 (comm constraints {'on' if comm_constraints else 'off'})",
          flush=True)
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="emulator.py", description="franka-sim FR3 emulator on loopback, offline")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build-mjcf", help="write the offline FR3 MJCF from franka-sim's shipped URDF")
    b.add_argument("--out", type=Path, default=DEFAULT_MJCF)
    b.add_argument("--armature", type=float, default=ARMATURE)
    b.add_argument("--damping", type=float, default=DAMPING)
    b.add_argument("--frictionloss", type=float, default=0.0, help="Coulomb friction on every joint, N m")
    b.add_argument("--payload-mass", type=float, default=0.0, help="a payload at the flange, kg")
    b.add_argument("--payload-com", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the payload's centre of mass in the flange's frame, m")
    s = sub.add_parser("serve", help="run franka-sim in the foreground")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; never 0.0.0.0 here)")
    s.add_argument("--mjcf", type=Path, default=Path(os.environ.get("FR3_MJCF") or DEFAULT_MJCF))
    s.add_argument("--no-comm-constraints", action="store_true",
                   help="do not trip communication_constraints_violation when commands stop")
    s.add_argument("--physics", choices=("stream", "free"), default="stream",
                   help="stream (default): one physics step per state sent, so a state's time is the arm's; "
                        "free: franka-sim's own physics loop, paced apart from its state stream")
    s.add_argument("--exit-with-parent", action="store_true", help="stop when the process that started us is gone")
    args = p.parse_args(argv)
    if args.cmd == "build-mjcf":
        out = build_mjcf(shipped_urdf(), args.out, args.armature, args.damping, args.frictionloss, args.payload_mass,
                         tuple(args.payload_com))
        print(f"wrote {out}")
        return 0
    if args.exit_with_parent:
        _exit_with_parent()
    return serve(args.host, args.mjcf, not args.no_comm_constraints, args.physics)


if __name__ == "__main__":
    sys.exit(main())
