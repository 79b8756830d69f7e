"""cqdt.models."""
