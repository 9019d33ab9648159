"""``vitreo ibvs ...``: autonomous intravitreal injection by visual servoing (paper 001)."""

from __future__ import annotations

import typer

ibvs_app = typer.Typer(
    help="Intravitreal-injection visual servoing (paper 001).", no_args_is_help=True
)


def register(app: typer.Typer) -> None:
    app.add_typer(ibvs_app, name="ibvs")
