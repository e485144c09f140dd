"""Write one JSON Schema file per model (``bioimp schemas export DIR``)."""

from __future__ import annotations

import json
from pathlib import Path

from schemas import ALL_MODELS

DEFAULT_DIR = Path(__file__).with_name("json")


def render() -> dict[str, str]:
    """File name -> file text, deterministic so a test can compare with the committed files."""
    out = {}
    for name, model in sorted(ALL_MODELS.items()):
        schema = model.model_json_schema()
        schema["$id"] = f"bioimp/{name}"
        out[f"{name}.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return out


def export(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for filename, text in render().items():
        path = directory / filename
        path.write_text(text)
        written.append(path)
    return written
