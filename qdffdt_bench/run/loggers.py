"""Where training metrics go besides metrics.jsonl / eval.jsonl (the run's record, kept by RunDir).

- ``csv`` (always): metrics.csv and value.csv beside the JSONL files, rewritten from them whenever
  they change, so a resumed run's CSV never holds rows the JSONL dropped;
- ``tensorboard`` (``--logger tensorboard``, the ``tensorboard`` extra): event files in ``<run>/tb``,
  scalars ``train/<metric>``, ``value/<stage>_loss`` and ``eval/score``; a resumed run purges the
  events after its checkpoint's step (SummaryWriter's ``purge_step``).
"""

from __future__ import annotations

import csv
import io

from ..store.runs import RunDir
from ..util.errors import BenchError
from ..util.files import atomic_write_text

LOGGERS = ("csv", "tensorboard")


def rows_to_csv(rows: list[dict]) -> str:
    """JSONL rows → CSV text; columns: ``step`` (and ``stage``) first, then every other key, sorted."""
    keys = sorted({k for r in rows for k in r})
    first = [k for k in ("stage", "step") if k in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=first + [k for k in keys if k not in first], extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


class Loggers:
    """The run's metric sinks: CSV mirrors of the JSONL logs, and TensorBoard when asked for."""

    def __init__(self, run: RunDir, names: tuple[str, ...] = ("csv",), resume_step: int = 0):
        self.check(names)
        self.run, self.tb = run, None
        if "tensorboard" in names:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(run.file("tb")), purge_step=resume_step or None)

    @staticmethod
    def check(names: tuple[str, ...]) -> None:
        """Fail before any training when a logger is unknown or its package is missing."""
        unknown = [n for n in names if n not in LOGGERS]
        if unknown:
            raise BenchError(f"--logger: unknown logger(s) {unknown} (known: {', '.join(LOGGERS)})")
        if "tensorboard" in names:
            try:
                import tensorboard  # noqa: F401
            except ImportError as exc:
                raise BenchError("--logger tensorboard needs the tensorboard package: "
                                 "pip install -e '.[tensorboard]'") from exc

    def metrics(self, rows: list[dict]) -> None:
        """Rows just appended to metrics.jsonl (policy stage)."""
        self._mirror(RunDir.METRICS)
        if self.tb is not None:
            for r in rows:
                for k, v in r.items():
                    if k != "step":
                        self.tb.add_scalar(f"train/{k}", v, r["step"])

    def value(self, stage: str, rows: list[dict]) -> None:
        """Rows just written to value.jsonl (stages 1-2)."""
        self._mirror(RunDir.VALUE)
        if self.tb is not None:
            for r in rows:
                self.tb.add_scalar(f"value/{stage}_loss", r["loss"], r["step"])

    def evaluation(self, step: int, score: float, ret: float) -> None:
        if self.tb is not None:
            self.tb.add_scalar("eval/score", score, step)
            self.tb.add_scalar("eval/return", ret, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()

    def _mirror(self, name: str) -> None:
        rows = self.run.read(name)
        atomic_write_text(self.run.file(name.replace(".jsonl", ".csv")), rows_to_csv(rows) if rows else "")
