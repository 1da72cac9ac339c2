"""dancingbox rt package."""
