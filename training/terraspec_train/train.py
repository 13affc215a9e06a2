"""`fit`: joint training of RS-Net and its co-learning heads; resumable, DDP-capable.

Loss = W_SPECTRUM * MSE(spectrum) + W_CLASS * (CE(class, trunk classifier) + CE(class,
spectrum-only classifier)) + W_CONDITION * CE(condition) + W_FRICTION * GaussianNLL(friction).
The context input carries the camera metadata; DROP_PROB of the training patches (drawn
per batch) have it dropped (all fields 0), as a camera without metadata sends.
`freeze_stem` trains dense block 2 and the heads on the cached output of the frozen stem
(STEM_VERSIONS rotations/flips per patch); `precision="bf16"` autocasts the forward pass.
Run under `torchrun --nproc_per_node K` for data-parallel training (gloo on CPU, NCCL on
CUDA); rank 0 writes checkpoints and the history.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn import functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from terraspec_train.aliases import Json
from terraspec_train.context import DROP_PROB, context_arrays, fixed_drop_mask, reference_exposure
from terraspec_train.data.generate import load_split, without_families
from terraspec_train.data.manifest import read_manifest
from terraspec_train.model import RSNet, build_model, load_densenet_trunk, model_from_config

#: Loss weights. MSE of reflectance is ~1e-3 when good, CE ~0.1, NLL ~-3: the weights
#: put the spectrum first (the paper's objective) and keep the heads from dominating.
W_SPECTRUM = 100.0
W_CLASS = 0.5
W_FRICTION = 0.1
W_CONDITION = 0.5
LR_FLOOR = 0.02  # cosine schedule ends at LR_FLOOR * lr


@dataclass
class FitConfig:
    """Arguments of `fit` (also stored in every checkpoint)."""

    data: str
    out: str
    preset: str = "cell"
    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0
    max_minutes: float = 0.0  # 0 = no wall-clock budget
    max_samples: int = 0  # 0 = no samples budget (per rank): equal compute whatever else runs
    threads: int = 2
    device: str = "auto"
    trunk_weights: str = ""  # local torchvision DenseNet-169 state dict
    freeze_trunk: bool = False
    limit_train: int = 0  # use only the first N training patches (0 = all)
    init_from: str = ""  # checkpoint whose tensors of matching name and shape start a fresh run
    exclude_family: str = ""  # render families left out of train and val, comma-separated (LOFO: "cie")
    precision: str = "auto"  # "auto", "fp32" or "bf16" (CPU/CUDA autocast; bench-train measures both)
    freeze_stem: bool = False  # freeze stem + dense block 1 + transition 1 and cache their output
    compile: bool = False  # torch.compile the training forward pass (bench-train measures the gain)


def joint_loss(out: dict[str, torch.Tensor], spec: torch.Tensor, label: torch.Tensor, fric: torch.Tensor,
               cond: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """The weighted joint loss and its parts (`out` is RSNet.forward_all's dict)."""
    s = out["spectrum"].float()
    mse = F.mse_loss(s, spec)
    ce = F.cross_entropy(out["class_logits_trunk"].float(), label)
    ce_spec = F.cross_entropy(out["class_logits_spectrum"].float(), label)
    ce_cond = F.cross_entropy(out["condition_logits"].float(), cond)
    fr = out["friction"].float()
    mu, logvar = fr[:, 0], fr[:, 1]
    # No-go classes (VAST sand) carry NaN friction: no friction target, still a class.
    ok = torch.isfinite(fric)
    f = torch.where(ok, fric, mu.detach())
    nll_i = 0.5 * (logvar + (f - mu) ** 2 * torch.exp(-logvar))
    nll = (nll_i * ok).sum() / ok.sum().clamp(min=1)
    total = W_SPECTRUM * mse + W_CLASS * (ce + ce_spec) + W_CONDITION * ce_cond + W_FRICTION * nll
    return total, {"mse": mse.item(), "ce": ce.item(), "ce_spec": ce_spec.item(), "ce_cond": ce_cond.item(),
                   "nll": nll.item()}


def autocast(precision: str, device: torch.device) -> torch.autocast:
    """Autocast context for `precision` ("bf16" or "fp32" = disabled)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def to_input(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 NHWC -> float NCHW in [0, 1] (the same scaling the ONNX graph does)."""
    return rgb.permute(0, 3, 1, 2).float() * (1.0 / 255.0)


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Random rotation by k*90 degrees and flip: ground seen from above has no 'up'."""
    k = int(torch.randint(0, 4, (1,), generator=gen))
    x = torch.rot90(x, k, dims=(2, 3))
    if int(torch.randint(0, 2, (1,), generator=gen)):
        x = torch.flip(x, dims=(3,))
    return x


def resolve_precision(precision: str, device: torch.device, cpu_flags: list[str] | None = None) -> str:
    """The precision a run computes in: `auto` is bf16 where the device has bf16 units (a
    CUDA device that supports it; a CPU with AVX512-BF16 or AMX-BF16, measured faster than
    fp32 there by `bench-train`), fp32 elsewhere (where bf16 autocast is emulated and slower);
    `fp32` and `bf16` are taken as given."""
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if cpu_flags is None:
        from terraspec_train.bench import cpu_flags as read_flags

        cpu_flags = read_flags()
    return "bf16" if {"avx512_bf16", "amx_bf16"} & set(cpu_flags) else "fp32"


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _tensors(root: Path, split: str, limit: int = 0, exclude_family: str = "",
             reference: float | None = None) -> dict[str, torch.Tensor]:
    """A split's tensors; `context` holds every patch's metadata (valid); `reference` = R
    (None: this split's own median, for the training split)."""
    arr = load_split(root, split)
    arr = without_families(arr, exclude_family)
    n = limit or len(arr["label"])
    arr = {k: v[:n] for k, v in arr.items()}
    ref = reference_exposure(arr) if reference is None else reference
    return {"rgb": torch.from_numpy(arr["rgb"]), "spectrum": torch.from_numpy(arr["spectrum"]),
            "label": torch.from_numpy(arr["label"].astype(np.int64)),
            "condition": torch.from_numpy(arr["condition"].astype(np.int64)),
            "friction": torch.from_numpy(arr["friction"]),
            "context": torch.from_numpy(context_arrays(arr, ref)),
            "reference": torch.tensor(ref, dtype=torch.float64)}


@torch.no_grad()
def validate(model: RSNet, data: dict[str, torch.Tensor], device: torch.device, batch: int = 256,
             precision: str = "fp32") -> dict[str, float]:
    """Spectral MSE, accuracies, friction MAE and joint loss on a split; every fifth patch
    without metadata (context_mask)."""
    model.eval()
    n = len(data["label"])
    keep = torch.from_numpy(fixed_drop_mask(n)).float()[:, None]
    tot = {"loss": 0.0, "mse": 0.0, "acc": 0.0, "acc_spec": 0.0, "cond_acc": 0.0, "fric_mae": 0.0}
    for i in range(0, n, batch):
        sl = slice(i, i + batch)
        ctx = (data["context"][sl] * keep[sl]).to(device)
        with autocast(precision, device):
            out = model.forward_all(to_input(data["rgb"][sl]).to(device), ctx)
        spec, lab, fr, cond = (data[k][sl].to(device) for k in ("spectrum", "label", "friction", "condition"))
        loss, parts = joint_loss(out, spec, lab, fr, cond)
        m = len(lab)
        tot["loss"] += loss.item() * m
        tot["mse"] += parts["mse"] * m
        tot["acc"] += (out["class_logits"].argmax(1) == lab).float().sum().item()
        tot["acc_spec"] += (out["class_logits_spectrum"].argmax(1) == lab).float().sum().item()
        tot["cond_acc"] += (out["condition_logits"].argmax(1) == cond).float().sum().item()
        tot["fric_mae"] += (out["friction"][:, 0].float() - fr).abs().nan_to_num(0.0).sum().item()
    return {k: v / n for k, v in tot.items()}


#: Augmented versions of every training patch whose stem output `--freeze-stem` caches.
STEM_VERSIONS = 4


def dihedral(x: torch.Tensor, k: int) -> torch.Tensor:
    """The k-th of the 8 rotations/flips of NCHW images (k = 0: identity)."""
    x = torch.rot90(x, k % 4, dims=(2, 3))
    return torch.flip(x, dims=(3,)) if k >= 4 else x


@torch.no_grad()
def stem_cache(model: RSNet, rgb: torch.Tensor, versions: int, seed: int, batch: int = 256) -> torch.Tensor:
    """Frozen stem output (bf16) of `versions` random rotations/flips of every patch:
    [versions, N, 128, h, w]; version 0 is the identity."""
    model.eval()
    g = torch.Generator().manual_seed(seed)
    ks = torch.randint(1, 8, (versions, len(rgb)), generator=g)
    ks[0] = 0
    out = []
    for v in range(versions):
        parts = []
        for i in range(0, len(rgb), batch):
            x = to_input(rgb[i:i + batch])
            x = torch.cat([dihedral(x[j:j + 1], int(ks[v, i + j])) for j in range(len(x))]) if v else x
            parts.append(model.trunk.stem((x - model.mean) / model.std).to(torch.bfloat16))
        out.append(torch.cat(parts))
    return torch.stack(out)


def _dist_setup() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def lr_at(cfg: FitConfig, progress: float) -> float:
    """Cosine schedule from lr to LR_FLOOR * lr over progress 0..1."""
    t = min(1.0, max(0.0, progress))
    return cfg.lr * (LR_FLOOR + (1 - LR_FLOOR) * 0.5 * (1 + math.cos(math.pi * t)))


class Schedule:
    """Training progress: the largest of epoch progress and the used shares of the time and
    samples budgets."""

    def __init__(self, cfg: FitConfig, start: float, epoch_samples: int = 0) -> None:
        self.cfg, self.start, self.epoch_samples = cfg, start, epoch_samples

    def progress(self, epoch: float) -> float:
        """Progress in [0, 1] at fractional epoch `epoch`."""
        p = epoch / max(1, self.cfg.epochs)
        if self.cfg.max_minutes > 0:
            p = max(p, (time.time() - self.start) / (self.cfg.max_minutes * 60))
        if self.cfg.max_samples > 0:
            p = max(p, epoch * self.epoch_samples / self.cfg.max_samples)
        return p

    def budgeted(self) -> bool:
        """Whether a budget (time or samples) may end the run inside an epoch."""
        return self.cfg.max_minutes > 0 or self.cfg.max_samples > 0


def _save(path: Path, model: RSNet, opt: torch.optim.Optimizer, state: Json, cfg: FitConfig) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "model_config": model.config(), "optimizer": opt.state_dict(),
                "state": state, "fit_config": asdict(cfg)}, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path) -> tuple[RSNet, Json]:
    """Rebuild the model from a checkpoint; returns (model in eval mode, checkpoint dict)."""
    ck: Json = torch.load(path, map_location="cpu", weights_only=False)
    model = model_from_config(ck["model_config"])
    model.load_state_dict(ck["model"])
    return model.eval(), ck


def warm_start(model: RSNet, path: Path) -> tuple[int, list[str]]:
    """Copy every tensor of checkpoint `path` whose name and shape match into `model`.

    Returns (tensors copied, names of the model's tensors left as initialised), so a run
    can start from a trained trunk after a head changed shape.
    """
    theirs = torch.load(path, map_location="cpu", weights_only=False)["model"]
    ours = model.state_dict()
    picked = {k: v for k, v in theirs.items() if k in ours and ours[k].shape == v.shape}
    model.load_state_dict(picked, strict=False)
    return len(picked), sorted(k for k in ours if k not in picked)


def _build(cfg: FitConfig, man: Json, reference: float) -> RSNet:
    model = build_model(cfg.preset, len(man["wavelengths_nm"]), len(man["classes"]), man["classes"],
                        man.get("conditions", ["dry", "wet", "icy"]))
    model.context_reference = reference
    if cfg.trunk_weights:
        n = load_densenet_trunk(model, Path(cfg.trunk_weights), cfg.freeze_trunk)
        print(f"fit: loaded {n} trunk tensors from {cfg.trunk_weights}")
    return model


Forward = Callable[[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]]


def forward_passes(ddp: torch.nn.Module, compile_: bool) -> tuple[Forward, Forward]:
    """The training forward passes (all outputs): from images, and from the cached frozen
    stem's output; `torch.compile`d when asked (the module and its checkpoints are unchanged)."""
    net = ddp.module if isinstance(ddp, DistributedDataParallel) else ddp
    assert isinstance(net, RSNet)

    def full(x: torch.Tensor, ctx: torch.Tensor) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = ddp(x, ctx, all_outputs=True)
        return out

    def from_stem(t1: torch.Tensor, ctx: torch.Tensor) -> dict[str, torch.Tensor]:
        return net.heads(net.trunk.from_stem(t1), ctx)

    if compile_:
        return torch.compile(full), torch.compile(from_stem)
    return full, from_stem


def _train_epoch(ddp: torch.nn.Module, forward: tuple[Forward, Forward], opt: torch.optim.Optimizer,
                 train: dict[str, torch.Tensor], perm: torch.Tensor, cfg: FitConfig, device: torch.device,
                 gen: torch.Generator, sched: tuple[Schedule, int], show: bool,
                 desc: str) -> tuple[dict[str, float], int, bool]:
    """One pass over `perm`; returns (mean parts, samples seen, stopped by the deadline)."""
    ddp.train()
    full, from_stem = forward
    sums = {"loss": 0.0, "mse": 0.0, "ce": 0.0, "ce_spec": 0.0, "ce_cond": 0.0, "nll": 0.0}
    seen, steps, stopped = 0, 0, False
    schedule, epoch = sched
    n_steps = max(1, math.ceil(len(perm) / cfg.batch_size))
    bar = tqdm(range(0, len(perm), cfg.batch_size), desc=desc, unit="batch", disable=not show, leave=False)
    for i in bar:
        progress = schedule.progress(epoch + steps / n_steps)
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, progress)
        idx = perm[i:i + cfg.batch_size]
        if "stem" in train:
            v = int(torch.randint(0, train["stem"].shape[0], (1,), generator=gen))
            t1 = train["stem"][v, idx].float().to(device)
        else:
            x = augment(to_input(train["rgb"][idx]), gen).to(device)
        spec, lab, fr, cond = (train[k][idx].to(device) for k in ("spectrum", "label", "friction", "condition"))
        keep = (torch.rand(len(idx), generator=gen) >= DROP_PROB).float()[:, None]
        ctx = (train["context"][idx] * keep).to(device)
        with autocast(cfg.precision, device):
            out = from_stem(t1, ctx) if "stem" in train else full(x, ctx)
        loss, parts = joint_loss(out, spec, lab, fr, cond)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sums["loss"] += loss.item()
        for k, part in parts.items():
            sums[k] += part
        seen += len(idx)
        steps += 1
        bar.set_postfix(loss=f"{loss.item():.3f}", mse=f"{parts['mse']:.4f}")
        if schedule.budgeted() and _any_rank(schedule.progress(epoch + steps / n_steps) >= 1.0):
            stopped = True
            break
    return {k: v / max(1, steps) for k, v in sums.items()}, seen, stopped


def _any_rank(flag: bool) -> bool:
    if not dist.is_initialized():
        return flag
    t = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(t)
    return bool(t.item() > 0)


def fit(cfg: FitConfig) -> Json:
    """Train (or resume from out/last.pt) and return the final state.

    Checkpoints: out/last.pt after every epoch (and when the time budget ends) and
    out/best.pt at the best validation loss; out/history.jsonl holds one line per epoch.
    """
    rank, world = _dist_setup()
    if cfg.freeze_stem and world > 1:
        raise ValueError("--freeze-stem runs the heads outside DistributedDataParallel's forward; "
                         "use one process")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed + rank)
    device = _device(cfg.device)
    # Resolved once here, so the checkpoints' fit_config and every history line record it.
    cfg.precision = resolve_precision(cfg.precision, device)
    root, out = Path(cfg.data), Path(cfg.out)
    man = read_manifest(root)
    train = _tensors(root, "train", cfg.limit_train, cfg.exclude_family)
    ref = float(train["reference"])
    val = _tensors(root, "val", 0, cfg.exclude_family, ref)
    model = _build(cfg, man, ref).to(device)
    if tuple(man["input_hw"]) != model.preset.input_hw:
        raise ValueError(f"dataset patches are {man['input_hw']} but preset {cfg.preset} "
                         f"takes {list(model.preset.input_hw)}")
    if cfg.freeze_stem:
        for mod in model.stem_modules():
            for prm in mod.parameters():
                prm.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    state: Json = {"epoch": 0, "best_val": float("inf"), "train_seconds": 0.0, "samples": 0}
    out.mkdir(parents=True, exist_ok=True)
    if (out / "last.pt").exists():
        ck = torch.load(out / "last.pt", map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        state = ck["state"]
        if rank == 0:
            print(f"fit: resuming from {out / 'last.pt'} at epoch {state['epoch']}")
    elif cfg.init_from:
        loaded, fresh = warm_start(model, Path(cfg.init_from))
        if rank == 0:
            print(f"fit: {loaded} tensors from {cfg.init_from}, {len(fresh)} fresh: {', '.join(fresh) or '-'}")
    if cfg.freeze_stem:
        t0 = time.time()
        train["stem"] = stem_cache(model, train["rgb"], STEM_VERSIONS, cfg.seed)
        if rank == 0:
            print(f"fit: cached the frozen stem's output of {STEM_VERSIONS} rotations/flips of "
                  f"{len(train['rgb'])} patches in {time.time() - t0:.0f} s", flush=True)
    ddp = DistributedDataParallel(model) if world > 1 else model
    forward = forward_passes(ddp, cfg.compile)
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    schedule = Schedule(cfg, time.time(), len(range(rank, len(train["label"]), world)))
    stopped = False
    while state["epoch"] < cfg.epochs and not stopped:
        ep = state["epoch"]
        perm = torch.randperm(len(train["label"]), generator=torch.Generator().manual_seed(cfg.seed + ep))
        perm = perm[rank::world]
        t0 = time.time()
        parts, seen, stopped = _train_epoch(ddp, forward, opt, train, perm, cfg, device, gen, (schedule, ep),
                                            rank == 0, f"epoch {ep + 1}/{cfg.epochs}")
        dt = time.time() - t0
        state["train_seconds"] += dt
        state["samples"] += seen * world
        if stopped and seen < len(perm):
            # A partial epoch is kept (weights) but counted as not finished.
            state["partial_epoch"] = ep
        else:
            state["epoch"] = ep + 1
        if rank == 0:
            v = validate(model, val, device)  # always fp32, so val losses compare across precisions
            rec = {"epoch": ep + 1, "lr": opt.param_groups[0]["lr"], "train": parts, "val": v,
                   "samples_per_s": seen * world / dt, "seconds": dt, "partial": stopped,
                   "precision": cfg.precision, "compiled": cfg.compile}
            with (out / "history.jsonl").open("a") as fh:
                fh.write(json.dumps(rec) + "\n")
            if v["loss"] < state["best_val"]:
                state["best_val"] = v["loss"]
                _save(out / "best.pt", model, opt, state, cfg)
            _save(out / "last.pt", model, opt, state, cfg)
            print(f"fit: epoch {ep + 1} train loss {parts['loss']:.4f} val loss {v['loss']:.4f} "
                  f"mse {v['mse']:.5f} acc {v['acc']:.3f} (spectrum-only {v['acc_spec']:.3f}) "
                  f"cond {v['cond_acc']:.3f} fric MAE {v['fric_mae']:.4f} {rec['samples_per_s']:.1f} samples/s",
                  flush=True)
    if rank == 0:
        print(f"fit: done, {state['epoch']} epochs, {state['samples']} samples in "
              f"{state['train_seconds'] / 60:.1f} min, best val loss {state['best_val']:.4f} -> {out}")
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return state
