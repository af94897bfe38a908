"""Observation normalizers (registered as ``standard``, ``identity``, ``image255``).

A normalizer is fitted on the dataset, applied to dataset observations once (numpy) and to
environment observations at evaluation, and saved in checkpoints.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..util.errors import BenchError


class Normalizer(Protocol):
    """What the core asks of a registered normalizer (``Registry.normalizers``' factories make one)."""

    def fit(self, observations: np.ndarray) -> Normalizer: ...

    def apply(self, obs: np.ndarray, inplace: bool = False) -> np.ndarray: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, d: dict) -> None: ...


class StandardNormalizer:
    """s ↦ (s − mean) / (std + 1e-6), statistics over the dataset's observations."""

    def __init__(self, mean: np.ndarray | None = None, std: np.ndarray | None = None):
        self.mean, self.std = mean, std

    def fit(self, observations: np.ndarray, chunk_bytes: int = 8 << 20) -> StandardNormalizer:
        """Mean and (population) std in float64, two passes over chunks of about ``chunk_bytes`` of float64
        temporaries: no float64 copy of the whole dataset (a 4M-step set would need 128 MB per observation
        float; 1M-row chunks of an 11-d hopper set alone cost 0.17 GiB of temporaries)."""
        n = len(observations)
        chunk = max(1, chunk_bytes // (8 * max(1, int(np.prod(observations.shape[1:])))))
        total = np.zeros(observations.shape[1:], np.float64)
        for i in range(0, n, chunk):
            total += observations[i:i + chunk].sum(0, dtype=np.float64)
        mean = total / n
        sq = np.zeros_like(mean)
        for i in range(0, n, chunk):
            d = observations[i:i + chunk] - mean  # float64
            np.square(d, out=d)
            sq += d.sum(0)
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(sq / n).astype(np.float32)
        return self

    def apply(self, obs: np.ndarray, inplace: bool = False) -> np.ndarray:
        """``inplace``: normalise ``obs`` itself when it is float32 (FlatData with a dataset it may consume)."""
        if self.mean is None or self.std is None:
            raise BenchError("StandardNormalizer: applied before fit() or load_state_dict()")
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
