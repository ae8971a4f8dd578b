"""The thesis's cuboid network (§3.3.2): ResNet-18 trunk, one classification head per task.

ResNet-18 from torchvision (`weights=None`: nothing is downloaded; `load_trunk_weights` takes a
user's torchvision checkpoint) pooled to a 512 vector (the thesis says 2048, which is
ResNet-50's; METHOD.md §5), then linear heads: size (k), ambient (6 faces x k), light presence
(5 faces x 2), light strength (5 x k) and light size (5 x k). `logits_per_task` lays them out in
data.TASKS order. Loss: the sum over tasks of the cross-entropy of that task's labelled pairs;
strength and size are labelled only where the face holds a light (data.MASKED), so those heads
learn only from lit faces, as in the thesis.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from cuboidmaps.errors import CuboidmapsError

from .data import FACES, LIGHT_FACES, TASKS, LabelSpace

FEATURES = 512


class CuboidNet(nn.Module):
    """(B, 3, S, S) float32 -> {"size": (B, k), "ambient": (B, 6, k), "light": (B, 5, 2),
    "strength": (B, 5, k), "light_size": (B, 5, k)} logits (faces in data.FACES /
    data.LIGHT_FACES order)."""

    def __init__(self, classes: dict, dropout: float = 0.0):
        super().__init__()
        from torchvision.models import resnet18
        trunk = resnet18(weights=None)
        trunk.fc = nn.Identity()
        self.trunk = trunk
        self.classes = dict(classes)
        # dropout on the pooled features, before every head (no parameters: a checkpoint of a
        # run with dropout loads into a model without it, which is what eval mode computes)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.size = nn.Linear(FEATURES, classes["size"])
        self.ambient = nn.Linear(FEATURES, len(FACES) * classes["ambient"])
        self.light = nn.Linear(FEATURES, len(LIGHT_FACES) * 2)
        self.strength = nn.Linear(FEATURES, len(LIGHT_FACES) * classes["strength"])
        self.light_size = nn.Linear(FEATURES, len(LIGHT_FACES) * classes["light_size"])

    def forward(self, x: torch.Tensor) -> dict:
        f = self.drop(self.trunk(x))
        b = f.shape[0]
        return {"size": self.size(f),
                "ambient": self.ambient(f).view(b, len(FACES), -1),
                "light": self.light(f).view(b, len(LIGHT_FACES), -1),
                "strength": self.strength(f).view(b, len(LIGHT_FACES), -1),
                "light_size": self.light_size(f).view(b, len(LIGHT_FACES), -1)}


def logits_per_task(out: dict) -> list[torch.Tensor]:
    """The network's output as one (B, k) logit tensor per data.TASKS entry."""
    res = []
    for prm, face in TASKS:
        if prm == "size":
            res.append(out["size"])
        else:
            faces = FACES if prm == "ambient" else LIGHT_FACES
            res.append(out[prm][:, faces.index(face)])
    return res


def loss(out: dict, labels: torch.Tensor, weights: list[torch.Tensor] | None = None,
         label_smoothing: float = 0.0) -> torch.Tensor:
    """Sum over tasks of the mean cross-entropy over the batch's labelled entries (-1 skipped;
    a task with none in the batch adds nothing). labels (B, len(TASKS)) int64; weights: per
    task (k,) class weights or None; label_smoothing: torch's (the target puts that much of
    its mass evenly over the k classes)."""
    total = out["size"].new_zeros(())
    for j, logits in enumerate(logits_per_task(out)):
        y = labels[:, j]
        ok = y >= 0
        if bool(ok.any()):
            total = total + F.cross_entropy(logits[ok], y[ok], weight=None if weights is None else weights[j],
                                            label_smoothing=label_smoothing)
    return total


def predict_classes(out: dict) -> torch.Tensor:
    """(B, len(TASKS)) int64 argmax class per task (strength and size predicted for every
    face; they count only where a light is predicted or, in scoring, present)."""
    return torch.stack([lg.argmax(dim=1) for lg in logits_per_task(out)], dim=1)


def build_model(space: LabelSpace | dict, weights: str | None = None, dropout: float = 0.0) -> CuboidNet:
    classes = space.classes if isinstance(space, LabelSpace) else space
    model = CuboidNet(classes, dropout)
    if weights:
        load_trunk_weights(model, weights)
    return model


def load_trunk_weights(model: CuboidNet, path: str | Path) -> None:
    """A torchvision ResNet-18 state dict (e.g. resnet18-f37072fd.pth) into the trunk; its fc
    layer is dropped (the heads are ours). CuboidmapsError naming the file for anything else."""
    path = Path(path)
    if not path.is_file():
        raise CuboidmapsError(path, "--weights", "file not found")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - damaged or foreign file
        raise CuboidmapsError(path, "--weights", f"not a torch checkpoint ({str(e).splitlines()[0][:100]})") from None
    if isinstance(sd, dict) and isinstance(sd.get("state_dict"), dict):
        sd = sd["state_dict"]
    if not isinstance(sd, dict):
        raise CuboidmapsError(path, "--weights", "expected a state dict")
    sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
    try:
        model.trunk.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        raise CuboidmapsError(path, "--weights", f"not a torchvision ResNet-18 ({str(e).splitlines()[0][:120]})") from None


def init_heads_to_prior(model: CuboidNet, prior: list) -> None:
    """Each head's bias := the log class prior of its task (data.log_prior, one (k,) array per
    data.TASKS entry) and its weight := 0, so the untrained network outputs the prior for every
    image and predicts the training majority class; training then learns departures from it
    (the gradient still reaches the weights at once: it is the logits' error times the
    features). Without it a from-scratch head starts at random classes, and the demo's few
    epochs on 214 pairs do not undo that (docs/training.md)."""
    with torch.no_grad():
        for j, (prm, face) in enumerate(TASKS):
            head = getattr(model, prm)
            k = len(prior[j])
            start = 0 if prm == "size" else (FACES if prm == "ambient" else LIGHT_FACES).index(face) * k
            head.bias[start:start + k] = torch.as_tensor(prior[j], dtype=head.bias.dtype)
            head.weight[start:start + k] = 0.0
