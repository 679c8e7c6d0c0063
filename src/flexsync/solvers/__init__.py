"""Integrators for the delayed closed loop: step grids, the NumPy reference, the kernel."""
