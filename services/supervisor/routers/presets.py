"""Gain presets with the paper's values."""

from __future__ import annotations

from fastapi import APIRouter

from schemas.messages import Gains
from schemas.presets import PRESETS, preset
from services.supervisor.deps import READ, READ_ERRORS

router = APIRouter(tags=["presets"], dependencies=READ)


@router.get("/presets", response_model=dict[str, Gains], responses=READ_ERRORS)
def list_presets() -> dict[str, Gains]:
    """Every preset by name (apply one with `POST /robots/{robot}/gains/preset/{name}`)."""
    return {name: preset(name) for name in PRESETS}
