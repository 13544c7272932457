"""The main job: one full SITL flight of the whole stack, with its report."""

from services.cli.sitl.app import build_parser, main

__all__ = ["build_parser", "main"]
