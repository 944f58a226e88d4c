"""The training progress of `vtgrasp train`, `finetune` and `experiment`: a tqdm bar over the epochs on a terminal.

The training loop (policy.training.train.train_model) reports every validation point to a callback; :class:`EpochBar` is that
callback. On a terminal it draws a bar over ``total_epochs`` (tqdm's rate in epochs per second and its ETA to the last
epoch: early stopping usually ends sooner) with the last validation figures beside it, and writes one line per finished
epoch above the bar. Off a terminal (CI, a log file) there is no bar: one plain line per validation point, as a log wants.
(Not a command: the CLI skips modules whose names start with an underscore.)
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

from tqdm import tqdm


def epoch_line(prefix: str, point: dict[str, Any]) -> str:
    auc = point.get("val_roc_auc")
    return (f"{prefix}epoch {point['epoch']:6.2f} step {point['step']:6d}  train loss {point['train_loss']:.4f}  "
            f"val loss {point['val_loss']:.4f}  val error {point['val_error_rate']:.4f}  "
            f"val AUC {'n/a' if auc is None else f'{auc:.3f}'}{'  *' if point.get('best') else ''}")


class EpochBar:
    """A progress callback for train_model; ``enabled`` None draws the bar only when ``stream`` is a terminal."""

    def __init__(self, prefix: str = "", *, total_epochs: float | None = None, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.prefix = prefix
        self.total_epochs = total_epochs
        self.stream = sys.stderr if stream is None else stream
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._bar: tqdm[Any] | None = None

    def __call__(self, point: dict[str, Any]) -> None:
        line = epoch_line(self.prefix, point)
        if not self.enabled:
            print(line, file=self.stream, flush=True)
            return
        if self._bar is None:
            self._bar = tqdm(total=self.total_epochs, unit="epoch", desc=self.prefix.strip() or "train", file=self.stream,
                             dynamic_ncols=True, bar_format="{desc}: {percentage:3.0f}%|{bar}| epoch {n:.2f}/{total_fmt} "
                                                            "[{elapsed}<{remaining}, {rate_fmt}]{postfix}")
        self._bar.update(float(point["epoch"]) - self._bar.n)
        auc = point.get("val_roc_auc")
        self._bar.set_postfix_str(f"val error {point['val_error_rate']:.4f}, AUC {'n/a' if auc is None else f'{auc:.3f}'}")
        if "best" in point:  # the end of an epoch: one line kept above the bar
            self._bar.write(line, file=self.stream)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __del__(self) -> None:  # callers that hand the bar to train_model and drop it still leave a finished line
        self.close()


__all__ = ["EpochBar", "epoch_line"]
