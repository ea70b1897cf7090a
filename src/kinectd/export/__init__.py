"""Exports of fused skeletons into file formats other tools read (see docs/export.md)."""
