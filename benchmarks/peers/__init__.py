"""Independent peer implementations of the flexsync closed loop (no flexsync code).

* :mod:`.jitcdde_closedloop` -- jitcdde (compiled C, adaptive Bogacki-Shampine),
* :mod:`.scipy_steps` -- method of steps with SciPy's DOP853 (also T = 0),
* :mod:`.problems` -- the paper's experiment and the benchmark ring.
"""
