"""``vitreo ibvs tables``: the paper's Tables 1-4 (placeholder until the experiment lands)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Commands are attached to ``ibvs_app`` at import; nothing else to do."""
