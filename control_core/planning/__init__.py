"""control_core.planning."""
