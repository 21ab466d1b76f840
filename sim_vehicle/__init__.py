"""An emulated PX4 / ArduPilot vehicle that real MAVLink clients accept (never imports companion)."""

__version__ = "0.1.0"
