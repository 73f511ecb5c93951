"""Thin nerfstudio glue: the sc4dgs method presets, the sc4dgs-data DataParser and the nerfstudio model."""
