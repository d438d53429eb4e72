"""control_core.control."""
