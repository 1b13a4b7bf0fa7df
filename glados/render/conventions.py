"""Rasterisation conventions shared by every backend (gsplat's "classic" mode).

``render(..., mode="antialiased")`` draws the same splats in the other convention viewers use
(gsplat's ``rasterize_mode="antialiased"``, Mip-Splatting, Spark's default): the same EPS2D
added to the 2D covariance, and each splat's opacity scaled by
sqrt(det(cov2d) / det(cov2d + EPS2D I)), which dims splats smaller than a pixel.
``mode="spark"`` is that convention as Spark 2 draws it by default: splats sorted front to back
by their distance from the camera (``sortRadial``) instead of their camera z, so that our renders
match what Spark shows (tests/test_web_tour.py measures it; docs/method.md, "Web export", has
the figures).

One place, so the CPU kernels, the pure-PyTorch reference and the CUDA path agree.
"""

TILE = 16            # tile side in pixels
EPS2D = 0.3          # low-pass filter added to the 2D covariance (px^2)
NEAR = 0.01          # Gaussians closer than this (camera z) are culled
EXTENT = 3.0         # binning extent in standard deviations (per axis)
ALPHA_MIN = 1.0 / 255.0   # contributions below this alpha are skipped
ALPHA_MAX = 0.99     # alpha clamp (INRIA)
T_MIN = 1e-4         # a pixel stops when its transmittance would fall to this
MODES = ("classic", "antialiased", "spark")
RADIAL_MODES = ("spark",)  # modes that sort by distance from the camera, not camera z
PIXEL_OFFSET = 0.5   # pixel (i, j) is sampled at (j + 0.5, i + 0.5); OpenCV K is shifted by it
