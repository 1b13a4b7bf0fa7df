"""``glados bench render``: the CPU rasteriser against the pure-PyTorch reference."""

from __future__ import annotations

import torch

from ..camera import look_at
from ..render import render
from ..splats import Gaussians
from .bench import Table, time_call


def benchmark_scene(n: int, seed: int = 0) -> Gaussians:
    """Means uniform in a 4x4x2 box 3-5 units in front of the camera; sigma
    log-normal around 0.03 (10k/N)^(1/3), so denser clouds have smaller splats."""
    gen = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=gen) * torch.tensor([4.0, 4.0, 2.0]) - torch.tensor([2.0, 2.0, -3.0])
    sigma = 0.03 * (10_000 / n) ** (1 / 3) * torch.exp(0.3 * torch.randn(n, 3, generator=gen))
    return Gaussians.from_params(
        means, sigma, torch.rand(n, 3, generator=gen), torch.sigmoid(torch.randn(n, generator=gen)),
        quats=torch.randn(n, 4, generator=gen),
    )


def _trainable(g: Gaussians) -> Gaussians:
    return Gaussians(
        provenance=g.provenance,
        **{k: v.clone().requires_grad_(True) for k, v in g.tensors().items() if k != "provenance"},
    )


def run(sizes=(10_000, 100_000), resolutions=(256, 512), reps: int = 5, ref_reps: int = 2) -> Table:
    rows = []
    for n in sizes:
        g = benchmark_scene(n)
        gt = _trainable(g)
        for res in resolutions:
            cam = look_at((0, 0, 0), (0, 0, 1), width=res, height=res, fov_y_deg=60)
            timings = {}
            for backend, r in (("cpu", reps), ("reference", ref_reps)):
                def fwd():
                    with torch.no_grad():
                        render(g, cam, backend=backend)

                def fwd_bwd():
                    out = render(gt, cam, backend=backend)
                    (out.rgb.sum() + out.alpha.sum()).backward()

                timings[backend] = (time_call(fwd, r), time_call(fwd_bwd, r))
            (cf, cb), (rf, rb) = timings["cpu"], timings["reference"]
            rows.append(
                [f"{n // 1000}k", f"{res}²", f"{cf * 1e3:.1f}", f"{cb * 1e3:.1f}", f"{rf * 1e3:.0f}", f"{rb * 1e3:.0f}",
                 f"{rf / cf:.1f}x", f"{rb / cb:.1f}x"]
            )
    return Table(
        title="render: CPU rasteriser vs pure-PyTorch reference",
        header=["N", "res", "cpu fwd ms", "cpu fwd+bwd ms", "ref fwd ms", "ref fwd+bwd ms", "fwd ratio", "fwd+bwd ratio"],
        rows=rows,
        notes=[
            "Wall time, best of the repetitions, both backends in the same process and scene "
            f"(cpu best of {reps}, reference best of {ref_reps}, after one warm-up call each).",
            "Targets (issue 2): fwd+bwd at 100k@256² ≥ 15x faster than the reference and ≤ 150 ms.",
        ],
    )
