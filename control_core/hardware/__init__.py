"""Drivers: the only way the real-time loop touches a platform (real or simulated)."""
from .interface import Driver, SensorFrame

__all__ = ["Driver", "SensorFrame"]
