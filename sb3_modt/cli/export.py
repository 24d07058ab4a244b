"""``sb3-modt export MODEL.zip --out policy.onnx``: write a trained model as an ONNX policy."""

from __future__ import annotations

import argparse
import json
import pathlib
import zipfile
from typing import Any


def load_any(path: str | pathlib.Path, device: str = "cpu") -> Any:
    """Load an sb3-modt model file, whichever algorithm saved it (the file's ``data`` names it)."""
    import sb3_modt

    path = pathlib.Path(path)
    if not path.exists() and pathlib.Path(f"{path}.zip").exists():
        path = pathlib.Path(f"{path}.zip")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not an sb3-modt model file ({type(error).__name__}: {error})") from error
    algorithm = data.get("algorithm") if isinstance(data, dict) else None
    cls = getattr(sb3_modt, str(algorithm), None) if isinstance(algorithm, str) else None
    if cls is None or not hasattr(cls, "load"):
        raise ValueError(f"{path}: not an sb3-modt model file (algorithm {algorithm!r} is not one sb3-modt has)")
    return cls.load(path, device=device)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", help="the model file (.zip) written by model.save()")
    parser.add_argument("--out", required=True, help="the .onnx file to write")
    parser.add_argument(
        "--precision",
        choices=("fp32", "int8"),
        default="fp32",
        help="fp32 (the model's actions) or int8 (quantized weights: faster on a CPU, actions off by ~1e-2)",
    )


def main(args: argparse.Namespace) -> int:
    from sb3_modt.deploy.export import export_onnx

    try:
        model = load_any(args.model)
        target = export_onnx(model, args.out, precision=args.precision)
    except ValueError as error:
        print(f"sb3-modt export: {error}")
        return 2
    size = target.stat().st_size / 1024
    print(f"wrote {target} ({type(model).__name__}, {size:.0f} KiB); run it with sb3_modt.deploy.OnnxPolicy")
    return 0
