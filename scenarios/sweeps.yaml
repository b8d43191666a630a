# The example: command latency 0-5 ms x a payload of 0.5-2 kg at the end effector from 2 s, on the
# computed-torque baseline; 3 x 3 = 9 scenarios, named computed_torque-lat_<ms>-kg_<mass>.
#   hil suite scenarios/sweeps.yaml --jobs 2
name: sweeps
description: computed torque under command latency x end-effector payload
scenarios:
  - sweep:
      base: computed_torque.yaml
      set:
        duration_s: 4
        disturbances: [{kind: payload, mass: 0.5, onset_s: 2}]
      vary:
        jitter.command_latency.constant_ms: {start: 0, stop: 5, step: 2.5, as: lat}
        disturbances.0.mass: {values: [0.5, 1, 2], as: kg}
