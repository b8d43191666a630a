"""The parts controller kinds are built of, none a kind itself: the condensed linear MPC (``mpc``), the linear
and nonlinear extended state observers (``geso``, ``neso``), the torque saturation filter (``saturation``) and
the loop-latency meter the controller process plans with (``latency``). A block imports no kind and not the
process (tests/test_architecture.py)."""
