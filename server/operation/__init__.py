"""server.operation."""
