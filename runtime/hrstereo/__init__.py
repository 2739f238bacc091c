"""hrstereo: onboard high-resolution stereo depth (PSMNU guidance + SGBMP)."""

__version__ = "0.1.0"
