"""The main job: one full SITL flight of the whole stack, with its report."""

from services.sitl.app import main

__all__ = ["main"]
