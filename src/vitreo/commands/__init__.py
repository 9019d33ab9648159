"""CLI sub-commands; each module has ``register(app: typer.Typer) -> None``."""
