"""Devices: the Arm, Tool and Camera interfaces and their backends (UR, Modbus, CANopen...)."""
