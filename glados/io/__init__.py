"""File formats at the edges: PLY, .splat, cameras.json, images, video."""
