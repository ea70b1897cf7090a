"""Sensor drivers: where a capture process gets its frames (one interface, kinectd.drivers.base).

Each native library is imported in exactly one module of this package.
"""
