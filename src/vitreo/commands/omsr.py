"""``vitreo omsr ...``: the OmSR experiments of paper 000 (reach, peel)."""

from __future__ import annotations

import typer

omsr_app = typer.Typer(help="OmSR experiments (paper 000).", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    app.add_typer(omsr_app, name="omsr")
