"""Deploy without PyTorch: export a model to ONNX, run it with numpy and onnxruntime.

- :func:`export_onnx` (needs PyTorch and ``onnx``; also ``sb3-modt export MODEL.zip --out policy.onnx``)
  writes one ONNX graph per model;
- :class:`OnnxPolicy` (needs only ``numpy`` and ``onnxruntime``) runs it with the model's ``predict()``
  contract. ``from sb3_modt.deploy import OnnxPolicy`` does not import PyTorch.
"""

from __future__ import annotations

import pathlib
from typing import Any

from sb3_modt.deploy.policy import OnnxContext, OnnxPolicy


def export_onnx(model: Any, path: str | pathlib.Path, precision: str = "fp32") -> pathlib.Path:
    """Write ``model`` as one ONNX graph; see :func:`sb3_modt.deploy.export.export_onnx`."""
    from sb3_modt.deploy.export import export_onnx as export

    return export(model, path, precision=precision)


__all__ = ["OnnxContext", "OnnxPolicy", "export_onnx"]
