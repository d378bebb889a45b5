"""Onboard server: FastAPI app, websocket hub, auth, safety supervisor, robot runtime and the CLI."""
