"""control_core.safety.offline."""
