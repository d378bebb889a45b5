"""Scan matching for a drift-free pose (pose source ``scanmatch``).

Layers, bottom up: ``field`` (the matcher's likelihood field), ``correlative`` (Olson-style
window search), ``gauss_newton`` (Hector-style refinement with the odometry prior),
``matcher`` (the three together), ``tracker`` (odometry increments as the prior).
"""
