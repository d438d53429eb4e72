"""control_core.model."""
