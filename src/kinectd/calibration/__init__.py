"""Extrinsic calibration: the sensors' poses in one world frame."""
