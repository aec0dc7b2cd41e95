"""sim: the simulated world for offline runs (plant, thrusters, arm, disturbances, mocap).

Pure step functions; no zenoh.  The bus shells live in ``sim/*_app`` modules.
"""
