# Benchmark: the default 3R run, 20 s, no jitter (bench/loop.py sets the clock).
name: bench_3r
robot: serial_3r
duration_s: 20
control_rate_hz: 100
controller: {kind: computed_torque, kp: 400, kd: 40}
path: {kind: hypotrochoid, c: 0.05, period_s: 10, centre: [0.55, 0.0, 0.25], plane: xy}
watchdog_ms: 50
