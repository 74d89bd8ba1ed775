"""The pure control law of the paper (eqs. (3)-(18)): no bus, no MuJoCo, no I/O."""
