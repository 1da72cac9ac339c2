"""dancingbox distill package."""
