"""Shared pieces of comanip: the robot description, whole-body kinematics, IK, messages and keys.

Nothing in this package imports zenoh except the transport helpers (`common.zenoh_config`).
"""
