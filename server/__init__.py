"""The operator console: FastAPI REST + websocket API, persistence, viser 3D view, CLI."""
