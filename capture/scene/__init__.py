"""The built-in synthetic scene: puppet motions, procedural textures, a small renderer."""
