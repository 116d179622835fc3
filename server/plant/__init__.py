"""The plant: what the controller drives and senses, simulated.

The MuJoCo simulation of SHER + I²RIS in the eye with its tissue and port forces
(``sim.py``), the simulated FBG tool and its lab calibration (``fbg.py``, ``lab.py``) and the
patient's eye motion (``patient.py``). The controller never imports this package: it sees
the plant only through the ``Robot`` protocol (``server/control/robot_interface.py``).
"""
