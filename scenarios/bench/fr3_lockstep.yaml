# Benchmark: the FR3 model at 200 Hz tracing a hypotrochoid around its ready pose, 20 s.
name: bench_fr3
robot: fr3
duration_s: 20
control_rate_hz: 200
controller: {kind: computed_torque, kp: 400, kd: 40}
path: {kind: hypotrochoid, c: 0.05, period_s: 10, plane: xy}
watchdog_ms: 50
