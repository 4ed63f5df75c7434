"""Non-finite loss/gradient guard: skip bad steps, roll back after repeated failures.

Runs that diverge to NaN otherwise collapse to a blank image and never recover.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


def grads_finite(params) -> bool:
    """True when every existing gradient is finite."""
    return all(torch.isfinite(p.grad).all() for p in params if p.grad is not None)


@dataclass
class DivergenceGuard:
    max_consecutive: int = 5  # bad steps in a row before rolling back
    lr_factor: float = 0.5  # learning-rate multiplier applied at each roll-back
    consecutive: int = 0
    skipped: int = 0
    rollbacks: int = 0

    def check(self, loss: torch.Tensor, params, agree=lambda ok: ok) -> bool:
        """Call after backward(); True = the step may be applied.

        agree: combines the verdicts of data-parallel ranks so all of them skip together."""
        ok = agree(bool(torch.isfinite(loss)) and grads_finite(params))
        if ok:
            self.consecutive = 0
        else:
            self.consecutive += 1
            self.skipped += 1
        return ok

    @property
    def needs_rollback(self) -> bool:
        return self.consecutive >= self.max_consecutive

    def rolled_back(self) -> None:
        self.consecutive = 0
        self.rollbacks += 1

    def state_dict(self) -> dict:
        return dict(skipped=self.skipped, rollbacks=self.rollbacks)

    def load_state_dict(self, state: dict) -> None:
        self.skipped, self.rollbacks = int(state.get("skipped", 0)), int(state.get("rollbacks", 0))
