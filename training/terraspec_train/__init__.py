"""terraspec-train: dataset generation, RS-Net training, evaluation and ONNX export."""

__version__ = "0.1.0"
