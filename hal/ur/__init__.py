"""Universal Robots arms (CB3 and e-Series) through ur_rtde (optional extra ``vtgrasp[ur]``).

- :mod:`hal.ur.rtde`: the RTDE wire format and the controller's state codes, pure (bytes in, typed values out).
- :mod:`hal.ur.arm`: :class:`~hal.ur.arm.URArm`, the :class:`~hal.interfaces.Arm` backend.
- :mod:`hal.ur.urscript`: a minimal URScript motion client (``movel``/``stopl`` text to the controller's script port).
- :mod:`hal.ur.emulator`: a controller stand-in that speaks RTDE, the dashboard protocol and those two URScript commands.

Importing this package imports no vendor library.
"""
