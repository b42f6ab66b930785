"""tiltd_sim: the simulator. Emulated motor firmware on a python-can bus over a physics plant.

Installed under the import name ``tiltd_sim`` (the source folder is ``sim/``).
"""
