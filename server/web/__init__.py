"""The web process: FastAPI app, auth, lease, viser relay, telemetry hub, dashboard."""
