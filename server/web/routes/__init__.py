"""The HTTP routes of the web process, one APIRouter per area; each endpoint takes the lab
service and the caller through FastAPI dependencies (server.web.deps), which tests override."""
