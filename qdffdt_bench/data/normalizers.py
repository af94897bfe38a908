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

    def fit(self, observations: np.ndarray) -> StandardNormalizer:
        obs = observations.astype(np.float64)
        self.mean = obs.mean(0).astype(np.float32)
        self.std = obs.std(0).astype(np.float32)
        return self

    def apply(self, obs: np.ndarray) -> np.ndarray:
        return ((obs - self.mean) / (self.std + 1e-6)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std}

    def load_state_dict(self, d: dict) -> None:
        self.mean, self.std = np.asarray(d["mean"]), np.asarray(d["std"])


class IdentityNormalizer:
    """Leaves observations as float32."""

    def fit(self, observations: np.ndarray) -> IdentityNormalizer:
        return self

    def apply(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass


class ImageNormalizer(IdentityNormalizer):
    """Keeps uint8 frames (4× less memory); ``nature_cnn`` divides by 255 on the fly."""

    def apply(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8)
