"""Rasterisation conventions shared by every backend (gsplat's "classic" mode).

One place, so the CPU kernels, the pure-PyTorch reference and the CUDA path agree.
"""

TILE = 16            # tile side in pixels
EPS2D = 0.3          # low-pass filter added to the 2D covariance (px^2)
NEAR = 0.01          # Gaussians closer than this (camera z) are culled
EXTENT = 3.0         # binning extent in standard deviations (per axis)
ALPHA_MIN = 1.0 / 255.0   # contributions below this alpha are skipped
ALPHA_MAX = 0.99     # alpha clamp (INRIA)
T_MIN = 1e-4         # a pixel stops when its transmittance would fall to this
PIXEL_OFFSET = 0.5   # pixel (i, j) is sampled at (j + 0.5, i + 0.5); OpenCV K is shifted by it
