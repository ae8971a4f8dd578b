"""`parametric-lights`: N spherical lights and an ambient term from the crop, seen at the point.

After Gardner et al. 2019 (Deep Parametric Indoor Lighting Estimation) and EMLight (Zhan et al.
2021): the network (baselines/encoders.CropNet over the 64 x 64 LDR crop and the source
camera's position in the passageway frame) predicts each light's 3D position relative to the
passageway's anchor, a size and an RGB, plus an ambient RGB (parametric/lights.py). At a query
point the lights are re-expressed (direction and solid angle from their positions) and drawn as
spherical Gaussians (baselines/sg.py) into a world-aligned map. The loss is on that map at the
training point (the destination panorama's centre, whose true map is the panorama): a
solid-angle weighted L1 in log space, so no matching of predicted to true lights is needed.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from ..encoders import (COMMON_DEMO_OPTIONS, COMMON_OPTIONS, CropMethod, CropNet, TrainingSet, crop_method_info,
                        grid_weights, irradiance_matrix, log_irradiance_loss, log_map_loss, mirror_map)
from ..method import Query
from . import lights as lt


class ParametricLights(CropMethod):
    name = "parametric-lights"
    info = crop_method_info(
        "N 3D lights (position from the passageway's anchor, size, RGB) + ambient from the crop, rendered as "
        "spherical Gaussians at the point",
        "Gardner et al. 2019, Deep Parametric Indoor Lighting Estimation; Zhan et al. 2021, EMLight")
    #: every option and its default (`cuboidmaps train ... --option KEY=VALUE`)
    defaults = {**COMMON_OPTIONS, "n_lights": 3, "irradiance_weight": 1.0, "flip": True}
    demo_options = COMMON_DEMO_OPTIONS
    extra_inputs = ("camera",)

    @classmethod
    def make_model(cls, cfg: Mapping[str, Any]) -> torch.nn.Module:
        o = cfg["options"]
        return CropNet(lt.n_outputs(o["n_lights"]), extra_dim=3, width=o["width"])

    @classmethod
    def targets(cls, tset: TrainingSet, cfg: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        n = len(tset.ids)
        mirrored = np.stack([mirror_map(t, ax) for t, ax in zip(tset.targets, tset.axes)]) if cfg["options"]["flip"] \
            else tset.targets
        return {"target": torch.from_numpy(tset.targets.reshape(n, -1, 3)),
                "target_mirrored": torch.from_numpy(mirrored.reshape(n, -1, 3)),
                "point": torch.from_numpy(tset.points),
                "axes": torch.from_numpy(tset.axes.astype(np.float32))}

    @classmethod
    def flip_targets(cls, batch, mask):
        """Mirrored samples: the mirrored true map, the point's frame x negated."""
        batch["target"] = torch.where(mask[:, None, None], batch["target_mirrored"], batch["target"])
        batch["point"] = batch["point"] * torch.stack([torch.where(mask, -1.0, 1.0), torch.ones_like(mask, dtype=torch.float32),
                                                       torch.ones_like(mask, dtype=torch.float32)], dim=1)
        return batch

    @classmethod
    def loss(cls, model, batch, cfg) -> torch.Tensor:
        o = cfg["options"]
        scale = float(cfg["radiance_scale"])
        lights = lt.decode(model(batch["crop"], batch["extra"]), o["n_lights"], scale)
        pred = lt.render(lights, batch["point"], batch["axes"], o["train_height"], o["train_width"])
        h, w = o["train_height"], o["train_width"]
        loss = log_map_loss(pred, batch["target"], grid_weights(h, w), scale)
        if o["irradiance_weight"]:
            loss = loss + o["irradiance_weight"] * log_irradiance_loss(pred, batch["target"], irradiance_matrix(h, w),
                                                                       scale)
        return loss

    def _lights(self, query: Query):
        raw, qi = self.net_outputs(query)
        return lt.decode(raw, self.config["options"]["n_lights"], float(self.config["radiance_scale"])), qi

    def predict_map(self, query: Query) -> np.ndarray:
        """(128, 256, 3) float32 world-aligned map at query.point (>= 0: lobes and ambient are)."""
        lights, qi = self._lights(query)
        h, w = self.info.output
        with torch.no_grad():
            m = lt.render(lights, torch.from_numpy(qi.point)[None], torch.from_numpy(qi.frame.axes.astype(np.float32))[None],
                          h, w)
        return m[0].reshape(h, w, 3).numpy().astype(np.float32)

    def describe(self, query: Query) -> dict:
        """The lights in the world (position m, radius m, RGB radiance) and as seen from the
        point (world direction, distance m, solid angle sr, lobe sharpness and peak), the
        ambient RGB and the passageway frame."""
        lights, qi = self._lights(query)
        with torch.no_grad():
            seen = lt.seen_from(lights, torch.from_numpy(qi.point)[None], lt.max_sharpness(self.info.output[1]))
        frame = qi.frame
        out = []
        for k in range(lights.positions.shape[1]):
            out.append({"position": frame.to_world(lights.positions[0, k].double().numpy()).tolist(),
                        "radius_m": float(lights.radii[0, k]), "rgb": lights.rgb[0, k].double().tolist(),
                        "direction": (frame.axes @ seen.directions[0, k].double().numpy()).tolist(),
                        "distance_m": float(seen.distances[0, k]), "solid_angle_sr": float(seen.solid_angles[0, k]),
                        "sharpness": float(seen.sharpness[0, k]), "amplitude": seen.amplitude[0, k].double().tolist()})
        return {"kind": "parametric-lights", "point": list(query.point), "frame": frame.to_json(),
                "ambient": lights.ambient[0].double().tolist(), "lights": out}
