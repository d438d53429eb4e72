"""server.halt."""
