"""The `terraspec-train` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _fixtures(a: argparse.Namespace) -> None:
    from terraspec_train.fixtures import write_fixtures

    paths = write_fixtures(a.dir, a.seed)
    print(f"wrote {len(paths)} contract fixtures to {a.dir}: {' '.join(p.name for p in paths)}")


def _novelty_reference(a: argparse.Namespace) -> None:
    from terraspec_train.fixtures import write_model_novelty_reference

    write_model_novelty_reference(a.model, a.out, a.seed)
    print(f"wrote the novelty reference of {a.model} to {a.out}")


def _ceiling(a: argparse.Namespace) -> None:
    import torch

    from terraspec_train.ceiling import spectral_ceiling

    torch.set_num_threads(a.threads)
    r = spectral_ceiling(a.data, a.epochs, a.seed)
    print(f"classifier-ceiling: the paper's classifier on true spectra: test accuracy "
          f"{r['test_accuracy']:.3f}, macro F1 {r['test_macro_f1']:.3f} (val accuracy {r['val_accuracy']:.3f})")


def _sizes(a: argparse.Namespace) -> dict[str, int]:
    from terraspec_train.data.generate import DEFAULT_SIZES

    return {k: getattr(a, k) for k in DEFAULT_SIZES if getattr(a, k) > 0}


def _make_dataset(a: argparse.Namespace) -> None:
    from terraspec_train.data.generate import make_dataset

    make_dataset(a.output, a.seed, _sizes(a))


def _fit(a: argparse.Namespace) -> None:
    from terraspec_train.train import FitConfig, fit

    fit(FitConfig(data=str(a.data), out=str(a.out), preset=a.preset, epochs=a.epochs,
                  batch_size=a.batch_size, lr=a.lr, seed=a.seed, max_minutes=a.max_minutes, max_samples=a.max_samples,
                  threads=a.threads, device=a.device, trunk_weights=str(a.trunk_weights or ""),
                  freeze_trunk=a.freeze_trunk, limit_train=a.limit_train,
                  init_from=str(a.init_from or ""), exclude_family=a.exclude_family,
                  precision=a.precision, freeze_stem=a.freeze_stem, compile=a.compile))


def _evaluate(a: argparse.Namespace) -> None:
    from terraspec_train.evaluate import evaluate

    evaluate(a.model, a.data, a.out, a.threads, a.lofo, a.lofo_minutes, a.lofo_epochs, a.lofo_recipe,
             str(a.lofo_init_from or ""), a.lofo_precision, a.lofo_also_exclude, a.lofo_samples)


def _export(a: argparse.Namespace) -> None:
    from terraspec_train.export import export_checkpoint

    export_checkpoint(a.checkpoint, a.data, a.metrics, a.output, a.class_head, a.threads, a.transfer_folds)


def _bench(a: argparse.Namespace) -> None:
    from terraspec_train.bench import bench

    bench(a.sizes, a.batches, a.threads, a.seconds, a.json)


def _bench_train(a: argparse.Namespace) -> None:
    from terraspec_train.bench import bench_train

    bench_train(a.variants.split(","), a.batch_size, a.steps, a.threads, a.json, a.rounds)


def _import_onnx(a: argparse.Namespace) -> None:
    import torch

    from terraspec_train.data.generate import load_split
    from terraspec_train.data.manifest import read_manifest
    from terraspec_train.model import build_model
    from terraspec_train.onnx_import import import_onnx

    torch.set_num_threads(a.threads)
    man = read_manifest(a.data)
    model = build_model("cell", len(man["wavelengths_nm"]), len(man["classes"]), man["classes"],
                        man.get("conditions"))
    rgb = load_split(a.data, "train")["rgb"][: a.patches]
    n, fresh = import_onnx(model, a.model, rgb)
    a.output.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": model.state_dict(), "model_config": model.config(), "source": str(a.model)}, a.output)
    print(f"import-onnx: {n} tensors from {a.model} -> {a.output}; {len(fresh)} left as initialised")


def _add_embedding(a: argparse.Namespace) -> None:
    from terraspec_train.embedding import add_embedding

    width = add_embedding(a.model, a.output or a.model)
    print(f"add-embedding: {a.output or a.model} has output embedding [N, {width}] (the pooled trunk features)")


def _load_vast(a: argparse.Namespace) -> None:
    from terraspec_train.vast import PAPER_TRAINED, load_vast

    load_vast(a.root, a.labels, a.output, a.size, a.classes or list(PAPER_TRAINED), a.seed, a.tile)


def _assets(a: argparse.Namespace) -> None:
    from terraspec_train.assets import make_assets

    make_assets(a.output, a.seed)


def _ints(s: str) -> list[int]:
    return [int(v) for v in s.split(",")]


def _add_sizes(p: argparse.ArgumentParser) -> None:
    from terraspec_train.data.generate import DEFAULT_SIZES

    for k, v in DEFAULT_SIZES.items():
        p.add_argument(f"--{k}", type=int, default=v, help=f"patches in the {k} split (default {v})")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="terraspec-train", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("make-dataset", help="render the physically based RGB/spectrum dataset")
    d.add_argument("--output", type=Path, default=Path("training/runs/data"))
    d.add_argument("--seed", type=int, default=0)
    _add_sizes(d)
    d.set_defaults(func=_make_dataset)
    t = sub.add_parser("fit", help="train RS-Net + heads (resumes from OUT/last.pt)")
    t.add_argument("--data", type=Path, default=Path("training/runs/data"))
    t.add_argument("--out", type=Path, default=Path("training/runs/cell"))
    t.add_argument("--preset", default="cell", choices=["cell", "paper"])
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--max-minutes", type=float, default=0.0, help="wall-clock budget of this run (0 = none)")
    t.add_argument("--max-samples", type=int, default=0,
                   help="training samples budget of this run (0 = none): equal compute whatever else runs")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1, ...")
    t.add_argument("--trunk-weights", type=Path, help="local torchvision DenseNet-169 state dict")
    t.add_argument("--freeze-trunk", action="store_true")
    t.add_argument("--limit-train", type=int, default=0, help="use only the first N training patches")
    t.add_argument("--init-from", type=Path,
                   help="start a fresh run from this checkpoint's tensors of matching name and shape")
    t.add_argument("--exclude-family", default="",
                   help="render families left out of train and val, comma-separated (e.g. cie,random)")
    t.add_argument("--freeze-stem", action="store_true",
                   help="freeze stem + dense block 1 + transition 1; train on their cached output of "
                        "4 rotations/flips per patch (about 2.5x fewer FLOPs per step)")
    t.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                   help="bf16: autocast the forward pass; auto: bf16 where the CPU has AVX512-BF16 or "
                        "AMX-BF16 (or CUDA supports it), fp32 elsewhere (bench-train measures the gain)")
    t.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                   help="torch.compile the forward pass (default; needs a C++ compiler, about 75-95 s of "
                        "warm-up): bench-train measured 1.3-1.7x on every CPU it ran on")
    t.set_defaults(func=_fit)
    e = sub.add_parser("evaluate", help="metrics, plots and a baseline for a .onnx or .pt model")
    e.add_argument("--model", type=Path, required=True, help=".onnx model or .pt checkpoint")
    e.add_argument("--data", type=Path, default=Path("training/runs/data"),
                   help="dataset directory; regenerated from the model's metadata if absent")
    e.add_argument("--out", type=Path, default=Path("models/eval"))
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--lofo", type=Path, help="leave-one-family-out directory: folds are trained there "
                   "(resumable; a fold with done.json is reused) and scored")
    e.add_argument("--lofo-minutes", type=float, default=4.0, help="wall-clock budget per fold")
    e.add_argument("--lofo-epochs", type=int, default=3, help="epoch cap per fold")
    e.add_argument("--lofo-recipe", default="fit", choices=["fit", "freeze-stem", "frozen"],
                   help="fit: the cell recipe per fold; freeze-stem: fit --freeze-stem from --lofo-init-from; "
                        "frozen: heads on the frozen trunk of --lofo-init-from")
    e.add_argument("--lofo-init-from", type=Path, help="checkpoint the folds start from (frozen: whose trunk)")
    e.add_argument("--lofo-precision", default="fp32", choices=["fp32", "bf16"])
    e.add_argument("--lofo-samples", type=int, default=0,
                   help="training samples per fold (0: none; the minutes and epochs still cap it)")
    e.add_argument("--lofo-also-exclude", default="",
                   help="render families every fold also leaves out (random: folds without camera randomisation)")
    e.set_defaults(func=_evaluate)
    x = sub.add_parser("export", help="export a checkpoint to ONNX per model contract v2")
    x.add_argument("--checkpoint", type=Path, required=True)
    x.add_argument("--data", type=Path, default=Path("training/runs/data"))
    x.add_argument("--metrics", type=Path, help="evaluate's metrics.json for terraspec.metrics")
    x.add_argument("--output", type=Path, default=Path("models/terraspec-rsnet-cell.onnx"))
    x.add_argument("--class-head", default="", choices=["", "trunk", "spectrum"],
                   help="material classifier feeding class_logits (default: the checkpoint's)")
    x.add_argument("--transfer-folds", type=Path,
                   help="leave-one-family-out directory (evaluate --lofo): its folds' held-out validation patches "
                        "fit factors on the temperatures, for cameras the model never saw")
    x.add_argument("--threads", type=int, default=2)
    x.set_defaults(func=_export)
    b = sub.add_parser("bench", help="PyTorch eager and ONNX Runtime img/s of the architecture")
    b.add_argument("--sizes", type=_ints, default=[48, 64], help="input sizes (px), comma-separated")
    b.add_argument("--batches", type=_ints, default=[1, 16])
    b.add_argument("--threads", type=_ints, default=[1, 2])
    b.add_argument("--seconds", type=float, default=2.0, help="measuring time per configuration")
    b.add_argument("--json", type=Path)
    b.set_defaults(func=_bench)
    bt = sub.add_parser("bench-train", help="training samples/s: fp32 vs bf16 autocast (and torch.compile)")
    bt.add_argument("--variants", default="fp32,bf16,fp32-compile,bf16-compile")
    bt.add_argument("--batch-size", type=int, default=64)
    bt.add_argument("--steps", type=int, default=8, help="measured training steps per variant and round")
    bt.add_argument("--rounds", type=int, default=3, help="alternating measurement rounds (median reported)")
    bt.add_argument("--threads", type=int, default=2)
    bt.add_argument("--json", type=Path)
    bt.set_defaults(func=_bench_train)
    io = sub.add_parser("import-onnx", help="turn an exported ONNX model into a checkpoint for fit --init-from")
    io.add_argument("--model", type=Path, required=True)
    io.add_argument("--data", type=Path, default=Path("training/runs/data2"),
                    help="dataset whose training patches rebuild the folded BatchNorm statistics")
    io.add_argument("--patches", type=int, default=2048)
    io.add_argument("--output", type=Path, required=True)
    io.add_argument("--threads", type=int, default=2)
    io.set_defaults(func=_import_onnx)
    v = sub.add_parser("load-vast", help="convert a VAST dataset tree (paper's data)")
    v.add_argument("root", type=Path)
    v.add_argument("--labels", type=Path, required=True, help="CSV of index,class rows")
    v.add_argument("--output", type=Path, default=Path("training/runs/vast"))
    v.add_argument("--size", type=int, default=224, help="tile size fed to the model (paper: 224)")
    v.add_argument("--classes", nargs="*", help="trained classes in label order; the rest are "
                   "the unseen split (default: the paper's asphalt brick grass ice sand tile)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--tile", action="store_true", help="cut 816 px tiles (VAST's classifier) instead of "
                   "resizing the whole image (the authors' RS-Net loader)")
    v.set_defaults(func=_load_vast)
    s = sub.add_parser("make-assets", help="ground tiles per (class, condition) for the synthetic camera")
    s.add_argument("--output", type=Path, default=Path("assets"))
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_assets)
    c = sub.add_parser("classifier-ceiling",
                       help="accuracy of the paper's spectrum-only classifier on the true spectra")
    c.add_argument("--data", type=Path, default=Path("training/runs/data"))
    c.add_argument("--epochs", type=int, default=40)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--threads", type=int, default=1)
    c.set_defaults(func=_ceiling)
    f = sub.add_parser("make-contract-fixtures", help="write contract ONNX fixtures (valid v2, valid v1 + broken)")
    f.add_argument("dir", type=Path)
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=_fixtures)
    ae = sub.add_parser("add-embedding", help="add the pooled trunk features as output embedding to an ONNX model")
    ae.add_argument("model", type=Path)
    ae.add_argument("--output", type=Path, help="where to write it (default: in place)")
    ae.set_defaults(func=_add_embedding)
    n = sub.add_parser("novelty-reference", help="write spectra and reference novelty scores for a model file")
    n.add_argument("model", type=Path)
    n.add_argument("out", type=Path)
    n.add_argument("--seed", type=int, default=0)
    n.set_defaults(func=_novelty_reference)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = _parser().parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
