"""`local-sh`: spherical-harmonic coefficients of the light at the query point, from the crop.

After Garon et al. 2019 (Fast Spatially-Varying Indoor Lighting Estimation): the network
(baselines/encoders.CropNet over the 64 x 64 LDR crop, with the query point's and the source
camera's coordinates in the passageway frame) predicts the SH coefficients (order >= 2, default
2: 9 x 3) of the map at the point, expressed in the passageway frame (so a turned home is the same
problem). Targets: the true map at the training point (the destination panorama) projected onto
the basis (solid-angle weighted; sh/harmonics.py). Loss: mean squared error of the coefficients
(in units of the run's radiance scale) plus `sphere_weight` x the L1 in log space of a rendered
diffuse sphere (`sphere_size` pixels, seen along the frame's y as a viewer looking in through
the passageway; irradiance by Ramamoorthi-Hanrahan's cosine-lobe convolution), the true sphere
being the same rendering of the true coefficients. The map returned is the SH series evaluated
at every pixel direction, clipped at 0 (a truncated series can dip below).
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, Mapping

import numpy as np
import torch

from ..encoders import COMMON_DEMO_OPTIONS, COMMON_OPTIONS, CropMethod, CropNet, TrainingSet, crop_method_info
from ..method import Query
from . import harmonics as sh


@lru_cache(maxsize=8)
def _sphere_matrix(size: int, order: int) -> torch.Tensor:
    mat, _ = sh.sphere_render_matrix(size, order)
    return torch.from_numpy(mat.astype(np.float32))


def frame_yaw(axes: np.ndarray) -> float:
    """Azimuth (radians) of a passageway frame's x axis (axes (3, 3), columns x, y, z = up):
    the frame is the world turned by this about z."""
    return math.atan2(float(axes[1, 0]), float(axes[0, 0]))


def _prior(order: int) -> torch.Tensor:
    """((order+1)^2, 3) float32: the coefficients of a constant map of one radiance scale, the
    network's starting point (its raw output is added to this)."""
    p = torch.zeros(sh.n_coefficients(order), 3)
    p[0] = math.sqrt(4.0 * math.pi)
    return p


class LocalSH(CropMethod):
    name = "local-sh"
    info = crop_method_info(
        "spherical-harmonic coefficients (order >= 2) of the light at the point from the crop and the point's "
        "coordinates",
        "Garon et al. 2019, Fast Spatially-Varying Indoor Lighting Estimation")
    #: every option and its default (`cuboidmaps train ... --option KEY=VALUE`)
    defaults = {**COMMON_OPTIONS, "order": 2, "sphere_size": 16, "sphere_weight": 4.0}
    demo_options = COMMON_DEMO_OPTIONS
    extra_inputs = ("camera", "point")

    @classmethod
    def options(cls, options):
        opts, epochs, seed = super().options(options)
        if not 2 <= opts["order"] <= 8:
            from cuboidmaps.errors import UsageError
            raise UsageError(None, "--option", f"local-sh: order must be 2..8, got {opts['order']}")
        return opts, epochs, seed

    @classmethod
    def make_model(cls, cfg: Mapping[str, Any]) -> torch.nn.Module:
        o = cfg["options"]
        return CropNet(sh.n_coefficients(o["order"]) * 3, extra_dim=6, width=o["width"])

    @classmethod
    def targets(cls, tset: TrainingSet, cfg: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Per sample: "coef" ((order+1)^2, 3) the true map's coefficients in its frame, over the
        radiance scale; "sphere" (M, 3) the diffuse sphere they render."""
        o = cfg["options"]
        scale = float(cfg["radiance_scale"])
        coef = np.stack([sh.frame_to_world_z(sh.project(t, o["order"]), -frame_yaw(ax))
                         for t, ax in zip(tset.targets, tset.axes)]) / scale
        coef = torch.from_numpy(coef.astype(np.float32))
        mat = _sphere_matrix(o["sphere_size"], o["order"])
        mirrored = coef * torch.from_numpy(sh.mirror_x_signs(o["order"]).astype(np.float32))[None, :, None]
        return {"coef": coef, "sphere": torch.matmul(mat, coef), "sphere_mirrored": torch.matmul(mat, mirrored)}

    @classmethod
    def flip_targets(cls, batch, mask):
        """Mirrored samples: coefficients of the mirrored map (exact signs, sh.mirror_x_signs)
        and the sphere they render."""
        order = int(round(math.sqrt(batch["coef"].shape[1]))) - 1
        signs = torch.from_numpy(sh.mirror_x_signs(order).astype(np.float32))
        sign = torch.where(mask[:, None], signs[None, :], torch.ones_like(signs)[None, :])
        batch["coef"] = batch["coef"] * sign[:, :, None]
        batch["sphere"] = torch.where(mask[:, None, None], batch["sphere_mirrored"], batch["sphere"])
        return batch

    @classmethod
    def coefficients(cls, raw: torch.Tensor, order: int) -> torch.Tensor:
        """Network output (B, (order+1)^2 * 3) -> coefficients (B, (order+1)^2, 3) over the scale."""
        return raw.reshape(raw.shape[0], -1, 3) + _prior(order)

    @classmethod
    def loss(cls, model, batch, cfg) -> torch.Tensor:
        o = cfg["options"]
        coef = cls.coefficients(model(batch["crop"], batch["extra"]), o["order"])
        coef_loss = ((coef - batch["coef"]) ** 2).mean()
        sphere = torch.matmul(_sphere_matrix(o["sphere_size"], o["order"]), coef)
        # a truncated series can render a sphere pixel below 0: log1p of the part >= 0
        sphere_loss = (torch.log1p(sphere.clamp_min(0.0)) - torch.log1p(batch["sphere"].clamp_min(0.0))).abs().mean()
        return coef_loss + o["sphere_weight"] * sphere_loss

    def frame_coefficients(self, query: Query):
        """((order+1)^2, 3) float64 coefficients in the query's passageway frame (HDR units x sr),
        and the query's inputs."""
        raw, qi = self.net_outputs(query)
        coef = self.coefficients(raw, self.config["options"]["order"])[0].double().numpy()
        return coef * float(self.config["radiance_scale"]), qi

    def predict_map(self, query: Query) -> np.ndarray:
        """(128, 256, 3) float32 world-aligned map: the series at each pixel, clipped at 0."""
        coef, qi = self.frame_coefficients(query)
        h, w = self.info.output
        world = sh.frame_to_world_z(coef, frame_yaw(qi.frame.axes))
        m = (sh.world_basis(h, w, self.config["options"]["order"]) @ world).reshape(h, w, 3)
        return np.clip(m, 0.0, None).astype(np.float32)

    def describe(self, query: Query) -> dict:
        """The coefficients in the passageway frame and in the world (index l^2 + l + m, real
        basis of sh/harmonics.py; HDR units x sr), the frame, and the irradiance the series
        gives on a floor facing up (E(+z), HDR units x sr)."""
        coef, qi = self.frame_coefficients(query)
        order = self.config["options"]["order"]
        world = sh.frame_to_world_z(coef, frame_yaw(qi.frame.axes))
        up = sh.irradiance(coef, qi.frame.axes.T @ np.array([0.0, 0.0, 1.0]))
        return {"kind": "local-sh", "order": order, "point": list(query.point), "frame": qi.frame.to_json(),
                "coefficients_frame": coef.tolist(), "coefficients_world": world.tolist(),
                "irradiance_up": up.tolist()}
