"""The real-time loop's runtime parts: the cycle pipeline (read → sensor rules → estimate →
statics and their rules), the halt latch, the slot of the one active controller with its mode
session, and the controllers themselves (``control_core.runtime.controllers``).

:class:`control_core.runtime.loop.ControlLoop` owns the lock and wires these together; nothing here
imports the server, the 3D view or the network.
"""
