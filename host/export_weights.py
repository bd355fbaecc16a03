"""`host export-weights`: calibrate and quantize a trained model, write the weight blob, the C++ header and a summary.

The blob (weights.bin) is what `host upload-weights` sends; the header (default_weights.h) is what the firmware
compiles in. Both come from the same bytes. With a recording, the summary also holds the quantization cost.
"""

from __future__ import annotations

import json
from pathlib import Path

from host import quantize as Q
from host import weights_blob as wb
from host.train import DataError, load_dataset, load_model

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "firmware" / "weights"
BLOB_NAME, HEADER_NAME, SUMMARY_NAME = "weights.bin", "default_weights.h", "weights.json"


def activation_ranges(file: dict, model, data_path: str | None):
    """Calibration ranges: from the recording if given, else those saved at training, else the training recording."""
    if data_path is None and file.get("activation_ranges"):
        return file["activation_ranges"], None
    path = data_path or file.get("data", {}).get("path")
    if not path or not Path(path).exists():
        raise DataError("the model file has no calibration ranges and its training recording is not here; "
                        "give --data RECORDING")
    data = load_dataset(path)
    data.norm = file["norm"]
    return Q.float_ranges(Q.float_parts(model), Q.calibration_commands(data)), data


def export(model_path: str | Path, out_dir: str | Path = DEFAULT_OUT, data_path: str | None = None,
           evaluate: bool = True) -> dict:
    model, file = load_model(model_path)
    if file["arch"] != "lstm":
        raise DataError(f"only LSTM models run on the firmware; '{model_path}' is a {file['arch']} model")
    if file["hidden"] not in Q.fx.SUPPORTED_HIDDEN:
        raise DataError(f"the firmware runs LSTM-{'/'.join(map(str, Q.fx.SUPPORTED_HIDDEN))}; "
                        f"'{model_path}' has {file['hidden']} units")
    ranges, data = activation_ranges(file, model, data_path)
    q = Q.quantize(file, model, ranges)
    blob = wb.pack(q)
    summary = {"model": str(model_path), "model_id": q.model_id.hex(), "hidden": q.hidden, "blob_bytes": len(blob),
               "blob_sha256": wb.digest(blob), "cell_frac": q.cell_frac, "head_frac": q.head_frac,
               "deadband_mN": [int(v) for v in q.lambda_mN], "activation_ranges": ranges, **Q.memory(q)}
    if evaluate and data is not None:
        summary["quantization"] = Q.quantization_report(file, model, q, Q.validation_pieces(data))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / BLOB_NAME).write_bytes(blob)
    brief = {k: summary[k] for k in ("model_id", "hidden", "blob_bytes", "cell_frac", "head_frac", "deadband_mN")}
    (out / HEADER_NAME).write_text(wb.header_text(blob, brief))
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
    return summary
