"""An emulated PX4 / ArduPilot vehicle that real MAVLink clients accept.

It never imports `companion`: the wire contract is checked from both sides.
"""

__version__ = "0.1.0"
