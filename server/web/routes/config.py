"""GET/PUT/PATCH /api/config: the configuration the next run starts from."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body

from ppam_core.config import ExperimentConfig
from server.web.deps import CONTROL, AuthFirstRoute, Lab, Operator
from server.web.schemas import PARTIAL_CONFIG_EXAMPLE

PartialConfig = Annotated[dict[str, Any], Body(
    description="partial configuration as nested JSON (keys as in GET /api/config); "
                "unknown keys and out-of-range values are refused with 422",
    examples=[PARTIAL_CONFIG_EXAMPLE],
)]


def config_router() -> APIRouter:
    router = APIRouter(route_class=AuthFirstRoute, tags=["config"])

    @router.get("/api/config", response_model=ExperimentConfig)
    def get_config(svc: Lab) -> dict:
        """The configuration the next run starts from (the schema is at /api/config/schema)."""
        return svc.config.model_dump(mode="json")

    @router.get("/api/config/schema")
    def config_schema() -> dict:
        return ExperimentConfig.model_json_schema()

    @router.put("/api/config", response_model=ExperimentConfig, responses=CONTROL)
    def put_config(svc: Lab, who: Operator, document: PartialConfig) -> dict:
        """Replace the configuration; keys left out take their defaults."""
        return svc.replace_config(document, who, strict=True).model_dump(mode="json")

    @router.patch("/api/config", response_model=ExperimentConfig, responses=CONTROL)
    def patch_config(svc: Lab, who: Operator, partial: PartialConfig) -> dict:
        """Change some keys of the configuration, keep the others."""
        return svc.update_config(partial, who, strict=True).model_dump(mode="json")

    return router
