"""dancingbox benchmarks."""
