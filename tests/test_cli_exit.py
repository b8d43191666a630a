"""``hil`` exits with its command's status even when a Zenoh subscriber declared on a daemon thread is still
hearing samples as the process ends (``hil conform`` runs its runner on one): without ``harness.cli.main.leave``
the callback thread woke during finalization and glibc aborted the process after its output, "FATAL:
exception not rethrown", exit 134 (7 of 10 runs of this child)."""

from __future__ import annotations

import subprocess
import sys

# a session on a daemon thread whose subscribers a second session floods, then a real hil command
CHILD = """
import sys, threading, time
from harness.transport.session import free_port, open_session
from harness.cli.main import main
port, box = free_port(), []
def listen():
    s = open_session(port, hub=True)
    box.append((s, [s.declare_subscriber(f"t/{i}", lambda sample: None) for i in range(4)]))
def talk():
    s = open_session(port)
    pubs = [s.declare_publisher(f"t/{i}") for i in range(4)]
    while True:
        for p in pubs:
            p.put(b"x")
        time.sleep(0.0005)
for fn in (listen, talk):
    threading.Thread(target=fn, daemon=True).start()
while not box:
    time.sleep(0.01)
time.sleep(0.3)
sys.argv = ["hil", "info", "--robot", "serial_3r"]
sys.exit(main())
"""


def test_hil_exits_with_its_status_while_a_daemon_threads_zenoh_subscriber_still_hears():
    for _ in range(3):
        r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60)
        assert "FATAL" not in r.stderr and r.returncode == 0, (r.returncode, r.stderr[-2000:])
        assert "serial_3r" in r.stdout  # the command's own output, flushed before the exit
