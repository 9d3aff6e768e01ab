"""Drivers turn the outside world into slam types (frames, ticks, IMU samples, poses)."""


class DriverError(Exception):
    """A source could not be read; the message says what was wrong and how to fix it."""
