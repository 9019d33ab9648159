"""The trained network as a :class:`vitreo.control.mapping_servo.DisplacementModel` (numpy in/out).

Control code never imports torch: it calls this adapter with feature vectors and gets the needle
displacement ``[t (m), q]`` back.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from vitreo.control.mapping_servo import FeatureNormaliser
from vitreo.learning.train import TrainedModel

FloatArray = NDArray[np.float64]


class NetworkDisplacementModel:
    """``f(s_target, s_current) -> dr`` (7,) with the network of a :class:`TrainedModel`."""

    def __init__(self, model: TrainedModel, threads: int = 1) -> None:
        torch.set_num_threads(threads)
        self.model = model
        self.network = model.network.eval()
        norm = model.normalisation
        self._mean = torch.as_tensor(norm.feature_mean, dtype=torch.float32)
        self._std = torch.as_tensor(norm.feature_std, dtype=torch.float32)
        self._scale = float(norm.translation_scale_m)
        self.normaliser = FeatureNormaliser(norm.feature_mean, norm.feature_std)

    def batch(self, s_target: FloatArray, s_current: FloatArray) -> FloatArray:
        """(N, F), (N, F) -> (N, 7) displacements, translation in metres."""
        with torch.inference_mode():
            zt = (torch.as_tensor(s_target, dtype=torch.float32) - self._mean) / self._std
            zc = (torch.as_tensor(s_current, dtype=torch.float32) - self._mean) / self._std
            out = self.network(zt, zc).double().numpy()
        out[:, :3] *= self._scale
        return out

    def __call__(self, s_target: FloatArray, s_current: FloatArray) -> FloatArray:
        return self.batch(np.asarray(s_target)[None], np.asarray(s_current)[None])[0]
