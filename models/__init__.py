"""dancingbox models package."""
