"""control_core.hardware.modbus."""
