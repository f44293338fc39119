"""What runs inside the FMUs: numpy and the standard library only.

``linear`` holds the matrices of the paper's loop (eq. 4, 5/7, 10, 15), ``core`` the
controller (eq. 2-11), ``plant`` the aircraft (eq. 1, 32-34), ``command`` the pitch command.
The FMUs bundle this folder (with ``racfmu/errors.py`` and ``racfmu/fmi/slave.py``) and
nothing else of racfmu.
"""
