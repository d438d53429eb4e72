"""control_core.hardware.sim."""
