"""Shared fixtures: small random scenes built by the tests, and the shared data path."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # one thread per worker (and per server it starts): as many workers as cores, not each
    # worker as many threads as cores on top of the others
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scenes"


def random_gaussians(n: int, seed: int = 0, sh_degree: int = 0, spread: float = 1.0, depth: float = 4.0):
    """n random Gaussians in a box in front of a camera at the origin looking +z."""
    from glados.splats import Gaussians

    gen = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=gen) - 0.5) * torch.tensor([2.0, 2.0, 1.0]) * spread
    means[:, 2] += depth
    scales = 0.04 * spread * torch.exp(0.4 * torch.randn(n, 3, generator=gen))
    g = Gaussians.from_params(
        means,
        scales,
        torch.rand(n, 3, generator=gen),
        torch.sigmoid(torch.randn(n, generator=gen) + 0.5),
        quats=torch.randn(n, 4, generator=gen),
        sh_degree=sh_degree,
    )
    if sh_degree:
        g.sh[:, 1:] = 0.2 * torch.randn(n, g.sh.shape[1] - 1, 3, generator=gen)
    return g


@pytest.fixture
def shared_scenes() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"the shared real-photo scenes are not beside this checkout ({SHARED_DATA} is absent)")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


def pytest_collection_modifyitems(session, config, items):
    """The modules with the most slow tests first: two xdist workers taking whole modules
    (``--dist loadfile``, in this order: ``--no-loadscope-reorder``) then end together, not
    one of them alone on a long module at the end. Within a module the order is kept."""
    cost: dict[str, int] = {}
    for item in items:
        cost[item.nodeid.split("::")[0]] = cost.get(item.nodeid.split("::")[0], 0) + \
            (20 if item.get_closest_marker("slow") else 1)
    items.sort(key=lambda item: -cost[item.nodeid.split("::")[0]])  # a stable sort: modules stay whole
