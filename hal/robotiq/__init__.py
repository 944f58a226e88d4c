"""Robotiq 3-Finger and 2F grippers over Modbus RTU.

One folder, fixed roles (see ../shared/STYLE.md):

- :mod:`~hal.robotiq.registers`: the register map (pure data) - :mod:`~hal.robotiq.rtu`: Modbus RTU framing and CRC (pure)
- :mod:`~hal.robotiq.codec`: register blocks <-> typed values (pure) - :mod:`~hal.robotiq.faults`: one fault table per model
- :mod:`~hal.robotiq.config`: :class:`RobotiqConfig` - :mod:`~hal.robotiq.transport`: pymodbus serial client, timeouts, retries
- :mod:`~hal.robotiq.driver`: :class:`RobotiqGripper` (``hal.interfaces.Gripper``) - :mod:`~hal.robotiq.poller`: status thread
- :mod:`~hal.robotiq.emulator` + :mod:`~hal.robotiq.mechanics`: a gripper on the wire, with fault injection

Importing this package imports no vendor library; ``driver`` and ``transport`` import pymodbus and pyserial.
"""
