"""The HIL harness, in layers; each imports only layers listed before it, and only those docs/architecture.md
allows (model and transport know nothing of each other; log uses transport, not model).

contract   wire messages and vocabulary, scenario schema, path specs, reference file, controller
           registry, errors (no MuJoCo, pinocchio or torch)
model      robots, dynamics (pinocchio), IK, solving a scenario's reference
transport  Zenoh sessions, a process's node, the plant endpoint shared by plant_sim and fr3_bridge
log        MCAP recorder, reader, seal, recover, replay, info, provenance
evaluate   metrics, checks and their verdicts, the results of runs, suite jobs and suites, baselines, audit
present    run plot, one-screen summary, suite HTML and junit
run        one run (prepare, launch, supervise, score), suites and their executor, data collection
cli        the ``hil`` command: the only place where harness and controller meet

The processes (controller, plant_sim, fr3_bridge) import contract, model and transport only, and never
each other.
"""
