"""cqdt.data."""
