"""Tokens in force (admin only): who holds which role, never the secrets."""

from __future__ import annotations

from fastapi import APIRouter, Request

from services.supervisor.deps import Admin, errors
from services.supervisor.models import TokenHolder
from services.supervisor.security import TokenSet

router = APIRouter(tags=["tokens"])


@router.get("/tokens", response_model=list[TokenHolder], responses=errors(401, 403))
def list_tokens(request: Request, _admin: Admin) -> list[TokenHolder]:
    """Every token's holder, role and source, as re-read from the token file now. Rotate by
    replacing the file: the next request uses it, no restart."""
    tokens: TokenSet = request.app.state.tokens
    return [TokenHolder(name=h.name, role=h.role, source=h.source) for h in tokens.holders()]
