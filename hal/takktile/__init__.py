"""TakkTile taxels (NXP MPL115A2 cells on TakkStrips) over Linux I2C or a CAN bridge. See docs/takktile.md.

Modules: ``mpl115a2`` (pure codec), ``processing`` (array logic shared with the sim), ``calibration``, ``i2c_transport``,
``can_protocol`` (pure codec of the bridge protocol, docs/takktile-can.md), ``can_transport``, ``array`` (the HAL
``TactileArray``, registry type ``"takktile"``), ``config``, and the emulators ``emulator_cells``, ``emulator_i2c``,
``emulator_can``. Importing this package imports no vendor library.
"""
