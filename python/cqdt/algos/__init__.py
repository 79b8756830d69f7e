"""cqdt.algos."""
