"""The model endpoints a researcher registers, which evaluators' runs, LLM human models and captioners name."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict

from askloop.agents.endpoint import BaseUrl, EndpointName, KeyVariable, ModelName


class EndpointCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [{"name": "local-qwen", "base_url": "http://127.0.0.1:8001/v1", "model": "Qwen/Qwen2.5-7B"}]
        },
    )

    name: EndpointName
    base_url: BaseUrl
    model: ModelName
    api_key_env: KeyVariable | None = None


class EndpointNamed(BaseModel):
    """A registered endpoint as an evaluator lists it: what to name and the model it serves, not where it is."""

    model_config = ConfigDict(from_attributes=True)

    name: EndpointName
    model: ModelName


class EndpointPublic(EndpointCreate):
    model_config = ConfigDict(from_attributes=True)

    created_at: datetime
