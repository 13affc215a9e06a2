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

from terraspec_train.aliases import Json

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

#: Width of the context embedding.
CONTEXT_EMBED = 32

#: log-variance limits of the friction head: sigma between 0.0067 and 2.7.
LOGVAR_MIN, LOGVAR_MAX = -10.0, 2.0
#: Width of the `embedding` output (model contract v3: at most 64).
EMBEDDING_DIM = 64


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
        out: torch.Tensor = self.conv2(self.relu2(self.norm2(self.conv1(self.relu1(self.norm1(x))))))
        return out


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


class Features(nn.Module):
    """The trunk's layers under torchvision's `features.*` names (not called as a whole)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv0 = nn.Conv2d(3, INIT_FEATURES, 7, stride=2, padding=3, bias=False)
        self.norm0 = nn.BatchNorm2d(INIT_FEATURES)
        self.relu0 = nn.ReLU(inplace=True)
        self.pool0 = nn.MaxPool2d(3, stride=2, padding=1)
        self.denseblock1 = DenseBlock(BLOCK1_LAYERS, INIT_FEATURES)
        ch1 = INIT_FEATURES + BLOCK1_LAYERS * GROWTH
        self.transition1 = Transition(ch1, ch1 // 2)
        self.denseblock2 = DenseBlock(BLOCK2_LAYERS, ch1 // 2)


class Trunk(nn.Module):
    """DenseNet-169 up to dense block 2; returns the 160-channel fused features."""

    def __init__(self) -> None:
        super().__init__()
        self.features = Features()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map normalized NCHW images to fused features [N, 160, H/8, W/8]."""
        return self.from_stem(self.stem(x))

    def stem(self, x: torch.Tensor) -> torch.Tensor:
        """Stem, dense block 1 and transition 1: [N, 128, H/8, W/8] (what `fit
        --freeze-stem` caches)."""
        f = self.features
        x = f.pool0(f.relu0(f.norm0(f.conv0(x))))
        x, _ = f.denseblock1(x)
        t1: torch.Tensor = f.transition1(x)
        return t1

    def from_stem(self, t1: torch.Tensor) -> torch.Tensor:
        """Dense block 2 on transition 1's output; the fused features."""
        f = self.features
        _, last = f.denseblock2(t1)
        return torch.cat([t1, last], 1)


class RSNet(nn.Module):
    """RS-Net (model contract v2): the paper's spectral head plus co-learning classifier,
    surface-condition and friction heads, and a per-patch camera `context` input.

    forward(x, ctx) takes float NCHW images in [0, 1] and context [N, K] and returns
    (spectrum [N, B], class_logits [N, C], condition_logits [N, M], friction [N, 2] =
    (mean, log-variance)). The friction mean is sum_c sum_m p(c) p(m) prior[c, m] plus a
    learned residual (docs/training.md).

    Two material classifiers are always trained side by side on the same trunk: the
    paper's spectrum-only one (`classifier_spec`) and the spectrum + trunk-texture one
    (`classifier`); `class_head` ("trunk" or "spectrum") picks which one feeds
    `class_logits` and the friction prior, so a leave-one-family-out comparison of the two
    needs one training per fold.
    """

    # Buffers (register_buffer), declared for the type checker.
    mean: torch.Tensor
    std: torch.Tensor
    friction_prior: torch.Tensor
    logvar_offset: torch.Tensor
    class_temperature: torch.Tensor
    condition_temperature: torch.Tensor
    embedding_mean: torch.Tensor
    embedding_projection: torch.Tensor

    def __init__(self, preset: Preset, n_bands: int, n_classes: int, n_context: int = 4,
                 n_conditions: int = 3, friction_prior: list[list[float]] | None = None,
                 class_head: str = "", logvar_offset: float = 0.0, context_reference: float = 1.0) -> None:
        super().__init__()
        #: R of `log2_exposure_rel` (seconds x gain), carried to the export's metadata.
        self.context_reference = float(context_reference)
        self.preset = preset
        self.n_bands = n_bands
        self.n_classes = n_classes
        self.n_context = n_context
        self.n_conditions = n_conditions
        self.class_head = class_head or ("trunk" if preset.classifier_reads_trunk else "spectrum")
        if self.class_head not in ("trunk", "spectrum"):
            raise ValueError(f"class_head must be 'trunk' or 'spectrum', not {self.class_head!r}")
        mean, std = ((0.5,) * 3, (0.5,) * 3) if preset.input_norm == "half" else (RGB_MEAN, RGB_STD)
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1))
        prior = torch.zeros(n_classes, n_conditions) if friction_prior is None else torch.tensor(friction_prior)
        if tuple(prior.shape) != (n_classes, n_conditions):
            raise ValueError(f"friction prior is {list(prior.shape)}, expected [{n_classes}, {n_conditions}]")
        self.register_buffer("friction_prior", prior.float())
        # Post-hoc variance calibration (export sets it from the validation split).
        self.register_buffer("logvar_offset", torch.tensor(float(logvar_offset)))
        # Post-hoc temperatures of the shipped class and condition logits (export fits them
        # on the validation split; 1 = uncalibrated). The friction head reads the
        # probabilities it was trained on, before the temperature.
        self.register_buffer("class_temperature", torch.tensor(1.0))
        self.register_buffer("condition_temperature", torch.tensor(1.0))
        # The embedding: the pooled trunk features, centred and projected on their main
        # directions (export sets both from the training split; zero until then).
        self.register_buffer("embedding_mean", torch.zeros(FUSED_CHANNELS))
        self.register_buffer("embedding_projection", torch.zeros(EMBEDDING_DIM, FUSED_CHANNELS))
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
        # Context: a small embedding, added to the spectral head's hidden layer (zero at
        # start, so a warm start from a v1 model begins as that model) and read by the
        # condition and friction heads.
        self.context_mlp = nn.Sequential(nn.Linear(n_context, CONTEXT_EMBED), nn.ReLU(),
                                         nn.Linear(CONTEXT_EMBED, CONTEXT_EMBED), nn.ReLU())
        self.context_to_hidden = nn.Linear(CONTEXT_EMBED, preset.hidden)
        nn.init.zeros_(self.context_to_hidden.weight)
        nn.init.zeros_(self.context_to_hidden.bias)
        texture_in = TRUNK_STATS * FUSED_CHANNELS
        # The paper's material classifier, a 4-layer fully connected net, in both variants.
        self.classifier = paper_classifier(n_bands + texture_in, n_classes)
        self.classifier_spec = paper_classifier(n_bands, n_classes)
        self.condition = nn.Sequential(
            nn.Linear(texture_in + n_bands + CONTEXT_EMBED, 128), nn.ReLU(),
            nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, n_conditions))
        self.friction_residual = nn.Sequential(
            nn.Linear(FUSED_CHANNELS + n_bands + CONTEXT_EMBED + n_classes + n_conditions, 128), nn.ReLU(),
            nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 2))
        last = self.friction_residual[-1]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)
        nn.init.constant_(last.bias, 0.0)
        with torch.no_grad():
            last.bias[1] = -5.0  # start at sigma ~0.08

    def stem_modules(self) -> list[nn.Module]:
        """The modules `Trunk.stem` runs (frozen by `fit --freeze-stem`)."""
        f = self.trunk.features
        return [f.conv0, f.norm0, f.denseblock1, f.transition1]

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The trunk's fused features [N, 160, H/8, W/8] of images in [0, 1]."""
        fused: torch.Tensor = self.trunk((x - self.mean) / self.std)
        return fused

    def forward_all(self, x: torch.Tensor, ctx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Every head's output, the unshipped classifier's logits included."""
        return self.heads(self.features(x), ctx)

    def heads(self, fused: torch.Tensor, ctx: torch.Tensor) -> dict[str, torch.Tensor]:
        """All heads on the trunk's fused features (see forward_all)."""
        e = self.context_mlp(ctx)
        y = F.relu(self.conv2(F.relu(self.conv1(fused))))
        y = F.relu(self.fc1(torch.flatten(y, 1)) + self.context_to_hidden(e))
        y = self.fc2(y)
        spectrum = torch.sigmoid(y) if self.preset.sigmoid_output else F.relu(y)
        pooled = fused.mean(dim=(2, 3))
        texture = torch.cat([pooled, fused.amax(dim=(2, 3)), fused.std(dim=(2, 3))], 1)
        logits_trunk = self.classifier(torch.cat([texture, spectrum], 1))
        logits_spec = self.classifier_spec(spectrum)
        logits = logits_trunk if self.class_head == "trunk" else logits_spec
        cond = self.condition(torch.cat([texture, spectrum, e], 1))
        p_cls, p_cond = F.softmax(logits, 1), F.softmax(cond, 1)
        prior = ((p_cls @ self.friction_prior) * p_cond).sum(1, keepdim=True)
        r = self.friction_residual(torch.cat([pooled, spectrum, e, p_cls, p_cond], 1))
        logvar = (r[:, 1:] + self.logvar_offset).clamp(LOGVAR_MIN, LOGVAR_MAX)
        friction = torch.cat([prior + r[:, :1], logvar], 1)
        embedding = (pooled - self.embedding_mean) @ self.embedding_projection.T
        return {"spectrum": spectrum, "class_logits": logits / self.class_temperature,
                "condition_logits": cond / self.condition_temperature, "friction": friction,
                "class_logits_trunk": logits_trunk, "class_logits_spectrum": logits_spec,
                "friction_prior_mean": prior, "embedding": embedding}

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, all_outputs: bool = False
                ) -> tuple[torch.Tensor, ...] | dict[str, torch.Tensor]:
        """Return (spectrum, class_logits, condition_logits, friction) for images in [0, 1]
        (`all_outputs`: forward_all's dict, how training calls it, also through DDP)."""
        o = self.forward_all(x, ctx)
        if all_outputs:
            return o
        return o["spectrum"], o["class_logits"], o["condition_logits"], o["friction"]

    def config(self) -> Json:
        """Constructor arguments, for checkpoints."""
        return {"preset": asdict(self.preset), "n_bands": self.n_bands, "n_classes": self.n_classes,
                "n_context": self.n_context, "n_conditions": self.n_conditions,
                "friction_prior": self.friction_prior.tolist(), "class_head": self.class_head,
                "logvar_offset": float(self.logvar_offset), "context_reference": self.context_reference}


def friction_prior_table(classes: list[str], conditions: list[str]) -> list[list[float]]:
    """Literature prior [C][M]: the midpoint of data/conditions.py's FRICTION range per
    (class, condition); 0 where the table has no entry (e.g. VAST's brick), so the
    residual head carries the whole value there."""
    from terraspec_train.data.conditions import FRICTION

    def mid(c: str, m: str) -> float:
        lo_hi = FRICTION.get(c, {}).get(m)
        return round(0.5 * (lo_hi[0] + lo_hi[1]), 4) if lo_hi else 0.0

    return [[mid(c, m) for m in conditions] for c in classes]


def build_model(preset: str, n_bands: int, n_classes: int, classes: list[str] | None = None,
                conditions: list[str] | None = None, n_context: int = 4, class_head: str = "") -> RSNet:
    """Build an RS-Net for a named preset; with class and condition names the friction
    prior is the literature table (else zeros, e.g. for a shape-only benchmark)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    conds = list(conditions or ("dry", "wet", "icy"))
    prior = friction_prior_table(classes, conds) if classes else None
    return RSNet(PRESETS[preset], n_bands, n_classes, n_context, len(conds), prior, class_head)


def model_from_config(cfg: Json) -> RSNet:
    """Rebuild an RS-Net from `RSNet.config()` output."""
    p = dict(cfg["preset"])
    p["input_hw"] = tuple(p["input_hw"])
    return RSNet(Preset(**p), cfg["n_bands"], cfg["n_classes"], cfg.get("n_context", 4),
                 cfg.get("n_conditions", 3), cfg.get("friction_prior"), cfg.get("class_head", ""),
                 cfg.get("logvar_offset", 0.0), cfg.get("context_reference", 1.0))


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
