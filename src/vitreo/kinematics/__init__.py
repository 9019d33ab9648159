"""kinematics layer (see docs/architecture.md)."""
