"""sensing layer (see docs/architecture.md)."""
