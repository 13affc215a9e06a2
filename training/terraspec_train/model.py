"""RS-Net (RGB to spectrum) with co-learning classifier and friction heads.

The trunk is DenseNet-169's stem, dense block 1, transition 1 and dense block 2, with
torchvision's parameter names so that a local torchvision DenseNet-169 state dict loads
into it. Taps: transition 1's pooled output (128 channels) and the 32 new channels of
dense block 2's last layer, concatenated to 160 channels (as in the authors' code).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

GROWTH = 32  # DenseNet-169 growth rate
BN_SIZE = 4  # bottleneck width multiplier
INIT_FEATURES = 64
BLOCK1_LAYERS = 6
BLOCK2_LAYERS = 12
FUSED_CHANNELS = 128 + GROWTH  # transition-1 pooled output + last layer's new channels

#: ImageNet statistics, applied inside the graph (the trunk's expected input scaling).
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)

#: Texture statistics per fused channel that a trunk-reading classifier sees: mean, max, std.
TRUNK_STATS = 3

#: log-variance limits of the friction head: sigma between 0.0067 and 2.7.
LOGVAR_MIN, LOGVAR_MAX = -10.0, 2.0


@dataclass(frozen=True)
class Preset:
    """Architecture choices that differ between the paper and deployment.

    Attributes:
        name: preset name recorded in the ONNX metadata.
        input_hw: fixed input height and width.
        head_padding: padding of the two 3x3 head convolutions (0 = valid, as the paper).
        hidden: width of the hidden fully connected layer.
        sigmoid_output: sigmoid on the spectrum (in [0, 1]); False = ReLU as the paper.
        classifier_reads_trunk: the classifier reads the trunk's texture statistics
            (per-channel mean, max and standard deviation of the fused features) beside
            the spectrum; False = the spectrum only, as the paper. Measured on this
            project's data, a spectrum-only classifier tops out at macro F1 0.83 even on
            the true spectra (docs/training.md), because materials overlap spectrally
            and differ in texture.
        input_norm: "imagenet" (ImageNet mean/std, so a torchvision trunk works as
            trained) or "half" (mean = std = 0.5 per channel, as the authors' EF-Net
            RS-Net loader normalises).
    """

    name: str
    input_hw: tuple[int, int]
    head_padding: int
    hidden: int
    sigmoid_output: bool
    classifier_reads_trunk: bool = False
    input_norm: str = "imagenet"


PRESETS: dict[str, Preset] = {
    # Exactly the authors' code: 224x224 -> 28x28 taps -> 24x24x9 = 5184 -> 1550 -> B, ReLU.
    # The paper's text says 1944 FC inputs; the authors' code (followed here) has 5184.
    "paper": Preset("paper", (224, 224), 0, 1550, False, input_norm="half"),
    # Deployment default: one 0.25 m map cell as 48x48 px -> 6x6 taps -> 6x6x9 = 324.
    "cell": Preset("cell", (48, 48), 1, 512, True, classifier_reads_trunk=True),
}


def paper_classifier(n_in: int, n_classes: int) -> nn.Sequential:
    """The paper's 4-layer fully connected material classifier: n_in -> 256 -> 128 -> 64 -> C."""
    return nn.Sequential(nn.Linear(n_in, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU(),
                         nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, n_classes))


class DenseLayer(nn.Module):
    """DenseNet bottleneck layer (BN-ReLU-Conv1x1-BN-ReLU-Conv3x3), torchvision names."""

    def __init__(self, in_ch: int) -> None:
        super().__init__()
        self.norm1 = nn.BatchNorm2d(in_ch)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv1 = nn.Conv2d(in_ch, BN_SIZE * GROWTH, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(BN_SIZE * GROWTH)
        self.relu2 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(BN_SIZE * GROWTH, GROWTH, 3, padding=1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the GROWTH new feature channels for input `x`."""
        return self.conv2(self.relu2(self.norm2(self.conv1(self.relu1(self.norm1(x))))))


class DenseBlock(nn.Module):
    """A dense block whose forward also returns the last layer's new channels."""

    def __init__(self, n_layers: int, in_ch: int) -> None:
        super().__init__()
        for i in range(n_layers):
            self.add_module(f"denselayer{i + 1}", DenseLayer(in_ch + i * GROWTH))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (concatenated block output, new channels of the last layer)."""
        feats = [x]
        new = x
        for layer in self.children():
            new = layer(torch.cat(feats, 1))
            feats.append(new)
        return torch.cat(feats, 1), new


class Transition(nn.Sequential):
    """DenseNet transition: BN-ReLU-Conv1x1-AvgPool2, torchvision names."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.norm = nn.BatchNorm2d(in_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv = nn.Conv2d(in_ch, out_ch, 1, bias=False)
        self.pool = nn.AvgPool2d(2, 2)


class Trunk(nn.Module):
    """DenseNet-169 up to dense block 2; returns the 160-channel fused features."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Module()
        f = self.features
        f.conv0 = nn.Conv2d(3, INIT_FEATURES, 7, stride=2, padding=3, bias=False)
        f.norm0 = nn.BatchNorm2d(INIT_FEATURES)
        f.relu0 = nn.ReLU(inplace=True)
        f.pool0 = nn.MaxPool2d(3, stride=2, padding=1)
        f.denseblock1 = DenseBlock(BLOCK1_LAYERS, INIT_FEATURES)
        ch1 = INIT_FEATURES + BLOCK1_LAYERS * GROWTH
        f.transition1 = Transition(ch1, ch1 // 2)
        f.denseblock2 = DenseBlock(BLOCK2_LAYERS, ch1 // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map normalized NCHW images to fused features [N, 160, H/8, W/8]."""
        f = self.features
        x = f.pool0(f.relu0(f.norm0(f.conv0(x))))
        x, _ = f.denseblock1(x)
        t1 = f.transition1(x)
        _, last = f.denseblock2(t1)
        return torch.cat([t1, last], 1)


class RSNet(nn.Module):
    """RS-Net with the paper's spectral head plus co-learning classifier and friction heads.

    forward() takes float NCHW images in [0, 1] and returns (spectrum [N, B],
    class_logits [N, C], friction [N, 2] = (mean, log-variance)).
    """

    def __init__(self, preset: Preset, n_bands: int, n_classes: int) -> None:
        super().__init__()
        self.preset = preset
        self.n_bands = n_bands
        self.n_classes = n_classes
        mean, std = ((0.5,) * 3, (0.5,) * 3) if preset.input_norm == "half" else (RGB_MEAN, RGB_STD)
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1))
        self.trunk = Trunk()
        p = preset.head_padding
        self.conv1 = nn.Conv2d(FUSED_CHANNELS, 64, 3, padding=p)
        self.conv2 = nn.Conv2d(64, 9, 3, padding=p)
        h, w = preset.input_hw
        th, tw = h // 8 - 4 + 4 * p, w // 8 - 4 + 4 * p
        if th <= 0 or tw <= 0:
            raise ValueError(f"input {h}x{w} too small for preset {preset.name}")
        self.fc1 = nn.Linear(9 * th * tw, preset.hidden)
        self.fc2 = nn.Linear(preset.hidden, n_bands)
        # The paper's material classifier: a 4-layer fully connected net on the spectrum
        # (and, with `classifier_reads_trunk`, on the trunk's texture statistics).
        class_in = n_bands + (TRUNK_STATS * FUSED_CHANNELS if preset.classifier_reads_trunk else 0)
        self.classifier = paper_classifier(class_in, n_classes)
        self.friction = nn.Sequential(
            nn.Linear(FUSED_CHANNELS + n_bands, 128), nn.ReLU(),
            nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 2),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return (spectrum, class_logits, friction) for images in [0, 1], NCHW."""
        fused = self.trunk((x - self.mean) / self.std)
        y = F.relu(self.conv2(F.relu(self.conv1(fused))))
        y = F.relu(self.fc1(torch.flatten(y, 1)))
        y = self.fc2(y)
        spectrum = torch.sigmoid(y) if self.preset.sigmoid_output else F.relu(y)
        pooled = fused.mean(dim=(2, 3))
        if self.preset.classifier_reads_trunk:
            texture = torch.cat([pooled, fused.amax(dim=(2, 3)), fused.std(dim=(2, 3))], 1)
            logits = self.classifier(torch.cat([texture, spectrum], 1))
        else:
            logits = self.classifier(spectrum)
        fr = self.friction(torch.cat([pooled, spectrum], 1))
        logvar = fr[:, 1:].clamp(LOGVAR_MIN, LOGVAR_MAX)
        return spectrum, logits, torch.cat([fr[:, :1], logvar], 1)

    def config(self) -> dict:
        """Constructor arguments, for checkpoints."""
        return {"preset": asdict(self.preset), "n_bands": self.n_bands, "n_classes": self.n_classes}


def build_model(preset: str, n_bands: int, n_classes: int) -> RSNet:
    """Build an RS-Net for a named preset."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return RSNet(PRESETS[preset], n_bands, n_classes)


def model_from_config(cfg: dict) -> RSNet:
    """Rebuild an RS-Net from `RSNet.config()` output."""
    p = dict(cfg["preset"])
    p["input_hw"] = tuple(p["input_hw"])
    return RSNet(Preset(**p), cfg["n_bands"], cfg["n_classes"])


def load_densenet_trunk(model: RSNet, path: Path, freeze: bool) -> int:
    """Load a local torchvision DenseNet-169 state dict into the trunk; never downloads.

    Returns the number of tensors loaded. Raises if any trunk tensor is missing.
    """
    state = torch.load(path, map_location="cpu", weights_only=True)
    trunk_keys = set(model.trunk.state_dict())
    picked = {k: v for k, v in state.items() if k in trunk_keys}
    missing = trunk_keys - set(picked)
    if missing:
        raise KeyError(f"{path}: {len(missing)} trunk tensors missing, e.g. {sorted(missing)[:3]}")
    model.trunk.load_state_dict(picked)
    if freeze:
        for prm in model.trunk.parameters():
            prm.requires_grad_(False)
    return len(picked)
