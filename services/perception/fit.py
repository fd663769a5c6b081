"""The supervised training loop both perception nets share (the U-Net backbone, CIL-PilotNet): epochs
of Adam steps on the batches' losses, a validation loss after each, and the weights of the best
epoch kept (the paper's "best checkpoint by validation loss")."""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch import nn


def fit(model: nn.Module, opt: torch.optim.Optimizer, epochs: int, batch_losses: Callable[[], Iterator[torch.Tensor]],
        validation_loss: Callable[[nn.Module], float], log: Callable[[str], object] = print) -> dict:
    """Train `model` for `epochs` (one pass of `batch_losses()` each: the loss of every training
    batch, computed with `model`); leave it in eval mode at its best validation loss. Returns
    {best_val_loss, best_epoch, history} (one row per epoch, also logged as JSON)."""
    best, best_state, history = float("inf"), copy.deepcopy(model.state_dict()), []
    started = time.perf_counter()
    for epoch in range(epochs):
        model.train()
        losses = []
        for loss in batch_losses():
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
        val = validation_loss(model)
        if val < best:
            best, best_state = val, copy.deepcopy(model.state_dict())
        history.append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "val_loss": val,
                        "wall_s": time.perf_counter() - started})
        log(json.dumps(history[-1]))
    model.load_state_dict(best_state)
    model.eval()
    best_epoch = int(np.argmin([h["val_loss"] for h in history])) + 1 if history else 0
    return {"best_val_loss": best, "best_epoch": best_epoch, "history": history}
