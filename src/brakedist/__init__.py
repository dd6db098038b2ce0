"""brakedist: emergency-braking distance from windshield accelerometer windows."""

__version__ = "0.1.0"
