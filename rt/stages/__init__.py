"""The live graph's stages, one module each (see :mod:`rt.worker` for the contract)."""
