"""Planning on the live grid: costmap, global planner, track controller, frontiers, navigator.

Pure and sans-I/O like the rest of ``mapping``: the server runtime (or ``sim.autonomy_eval``)
feeds poses, grids and scans in and takes (linear, angular) velocity requests out, which it
hands to the safety supervisor exactly like teleop. Nothing here talks to the PLC.
"""
