"""One row of a benchmark report: a figure, and the baseline it is compared with."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    baseline_name: str = ""
    baseline: float | None = None
    target: str = ""

    def line(self) -> str:
        text = f"{self.name:<52} {self.value:>12,.1f} {self.unit}"
        if self.baseline is not None:
            ratio = self.value / self.baseline if self.baseline else float("inf")
            text += f"   vs {self.baseline_name} {self.baseline:,.1f} {self.unit}: ratio {ratio:.3g}"
        if self.target:
            text += f"   (target: {self.target})"
        return text
