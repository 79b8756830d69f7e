"""cqdt.critics."""
