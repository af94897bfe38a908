"""Observation normalizers (registered as ``standard``, ``identity``, ``image255``).

A normalizer is fitted on the dataset, applied to dataset observations once (numpy) and to
environment observations at evaluation, and saved in checkpoints.
"""

from __future__ import annotations

import numpy as np


class StandardNormalizer:
    """s ↦ (s − mean) / (std + 1e-6), statistics over the dataset's observations."""

    def __init__(self, mean: np.ndarray | None = None, std: np.ndarray | None = None):
        self.mean, self.std = mean, std

    def fit(self, observations: np.ndarray, chunk: int = 1 << 20) -> StandardNormalizer:
        """Mean and (population) std in float64, two passes over chunks of ``chunk`` rows: no float64 copy
        of the whole dataset (a 4M-step set would need 128 MB per observation float)."""
        n = len(observations)
        total = np.zeros(observations.shape[1:], np.float64)
        for i in range(0, n, chunk):
            total += observations[i:i + chunk].sum(0, dtype=np.float64)
        mean = total / n
        sq = np.zeros_like(mean)
        for i in range(0, n, chunk):
            sq += np.square(observations[i:i + chunk] - mean).sum(0)
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(sq / n).astype(np.float32)
        return self

    def apply(self, obs: np.ndarray, inplace: bool = False) -> np.ndarray:
        """``inplace``: normalise ``obs`` itself when it is float32 (FlatData with a dataset it may consume)."""
        out = obs if inplace and obs.dtype == np.float32 else np.array(obs, dtype=np.float32)
        out -= self.mean
        out /= self.std + 1e-6
        return out

    def state_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std}

    def load_state_dict(self, d: dict) -> None:
        self.mean, self.std = np.asarray(d["mean"]), np.asarray(d["std"])


class IdentityNormalizer:
    """Leaves observations as float32."""

    def fit(self, observations: np.ndarray) -> IdentityNormalizer:
        return self

    def apply(self, obs: np.ndarray, inplace: bool = False) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass


class ImageNormalizer(IdentityNormalizer):
    """Keeps uint8 frames (4× less memory); ``nature_cnn`` divides by 255 on the fly."""

    def apply(self, obs: np.ndarray, inplace: bool = False) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8)
