"""calibopt: design and run the in-flight calibration of a 3D orbital gyrocompass."""

__version__ = "0.1.0"
