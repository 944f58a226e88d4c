"""The Robotiq 3F manual's example Modbus RTU frames (slave 9), shared by the codec, emulator and driver tests."""

ACTIVATE = bytes.fromhex("09 10 03 E8 00 03 06 01 00 00 00 00 00 72 E1")  # rACT = 1
CLOSE_BASIC = bytes.fromhex("09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29")  # basic mode, close at full speed and force
