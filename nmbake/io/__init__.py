"""The only code in nmbake that touches files: images (OpenImageIO) and meshes."""
