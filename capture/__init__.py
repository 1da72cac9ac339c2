"""dancingbox capture package."""
