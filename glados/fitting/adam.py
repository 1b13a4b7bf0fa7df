"""Adam, the optimiser every fit and the alignment use."""

from __future__ import annotations

import torch

__all__ = ["Adam"]


class Adam:
    """Adam on one tensor, updated in place; ``lr`` may change between steps (a schedule).

    torch's fused kernel is called directly: ``torch.optim.Adam`` imports ``torch._dynamo``
    on first use (3 s in every process that fits), and the fused kernel is 5x the plain loop
    on a splat scene's tensors. The plain update is the fallback where torch has no kernel."""

    def __init__(self, value: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        self.value, self.lr, self.betas, self.eps = value, lr, betas, eps
        self.m, self.v = torch.zeros_like(value), torch.zeros_like(value)
        self.steps = torch.zeros((), dtype=torch.float32)

    def step(self, grad: torch.Tensor) -> None:
        # the fused kernel reads a strided gradient (a slice of a concatenation's) as if it
        # were dense: made dense first (free when it is)
        grad = grad.contiguous()
        self.steps += 1
        b1, b2 = self.betas
        fused = getattr(torch, "_fused_adam_", None)
        if fused is not None:
            fused([self.value], [grad], [self.m], [self.v], [], [self.steps], lr=self.lr, beta1=b1, beta2=b2,
                  weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
            return
        t = float(self.steps)
        self.m.mul_(b1).add_(grad, alpha=1 - b1)
        self.v.mul_(b2).addcmul_(grad, grad, value=1 - b2)
        denom = (self.v / (1 - b2 ** t)).sqrt_().add_(self.eps)
        self.value.addcdiv_(self.m, denom, value=-self.lr / (1 - b1 ** t))
