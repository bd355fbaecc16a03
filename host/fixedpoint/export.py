"""`host export-weights`: calibrate and quantize a trained model, write the weight blob, the C++ header and a summary.

The blob (weights.bin) is what `host upload-weights` sends; the header (default_weights.h) is what the firmware
compiles in. Both come from the same bytes. With a recording, the summary also holds the quantization cost. The blob
carries the training region (host/data/region.py): the model file's, or computed from --region-from RECORDING.
"""

from __future__ import annotations

import json
from pathlib import Path

from host.fixedpoint import quantize as Q
from host.fixedpoint import blob as wb
from host.data.region import face_names
from host._checkout import ROOT
from host.learn.train import DataError, cable_count, check_robot_identity, check_same_robot, load_dataset, load_model

DEFAULT_OUT = ROOT / "firmware" / "weights"  # only in a checkout: see export()
BLOB_NAME, HEADER_NAME, SUMMARY_NAME = "weights.bin", "default_weights.h", "weights.json"


def activation_ranges(file: dict, model, data_path: str | None, evaluate: bool = False, other_robot: bool = False,
                      notes: list | None = None):
    """Calibration ranges: from the recording if given, else those saved at training, else the training recording.
    evaluate: the recording will also score the quantized model, so its validation block is checked first.
    A recording of another robot: DataError unless other_robot (the difference then appended to notes)."""
    if data_path is None and file.get("activation_ranges"):
        return file["activation_ranges"], None
    path = data_path or file.get("data", {}).get("path")
    if not path or not Path(path).exists():
        raise DataError("the model file has no calibration ranges and its training recording is not here; "
                        "give --data RECORDING")
    data = load_dataset(path)
    # ranges from another robot's commands would quantize for the wrong robot
    _note(notes, check_same_robot(file, data, other_robot), f"--data {path}")
    if evaluate:
        Q.check_validation_length(data)  # before the ranges' minutes of work, not after them
    data.norm = file["norm"]
    return Q.float_ranges(Q.float_parts(model), Q.calibration_commands(data)), data


def _note(notes: list | None, difference: str | None, what: str) -> None:
    if difference is not None and notes is not None:
        notes.append(f"{what}: {difference}")


def training_region(file: dict, region_from: str | None, warn=None, other_robot: bool = False,
                    notes: list | None = None):
    """The region the controller must stay in: from the recording `region_from` if given, else the model file's
    own; (region or None for unbounded, where it came from). A model without one is unbounded, with a warning."""
    from host.data import region as R

    if region_from is not None:
        if not Path(region_from).exists():
            raise DataError(f"recording '{region_from}' (--region-from) does not exist")
        from host.data.recording import RecordingError, open_recording

        from host.plant import plant_identity

        try:
            recording = open_recording(region_from)
            commands = recording.cable_array("command")
        except (RecordingError, R.RegionError, KeyError) as exc:
            raise DataError(f"recording '{region_from}' (--region-from): {exc}") from None
        try:  # the same rule as --data's
            difference = check_robot_identity(file, plant_identity(recording.meta.get("plant")), other_robot)
        except DataError as exc:
            raise DataError(f"recording '{region_from}' (--region-from): {exc}") from None
        _note(notes, difference, f"--region-from {region_from}")
        try:
            return R.from_commands(commands), f"{region_from} ({len(commands)} commands)"
        except R.RegionError as exc:
            raise DataError(f"recording '{region_from}' (--region-from): {exc}") from None
    if file.get("region") is not None:
        return file["region"], "model file"
    if warn is not None:
        warn("the model file carries no training region: the firmware will not bound the controller; "
             "give --region-from RECORDING (its training recording)")
    return None, None


def deadband_for(file: dict, method: str) -> dict:
    """The model file's deadband entries for the blob: "model" keeps its own (a calibrated head where it has one),
    "fixed" its fixed lambda (an uncertainty head's ceiling, the rest quantile), "paper" 1.25 x each cable's
    validation MAE (paper Sec. IV): to compare deadbands on one trained model."""
    from host.learn.train import choose_deadband

    if method == "model":
        return {"deadband_N": list(file["deadband_N"]), "deadband": file.get("deadband") or {}}
    if method == "fixed":
        return {"deadband_N": list(file["deadband_N"]), "deadband": {"method": "fixed"}}
    chosen = choose_deadband(method, file["validation"], None)
    return {"deadband_N": chosen["lambda_N"], "deadband": chosen}


def export(model_path: str | Path, out_dir: str | Path = DEFAULT_OUT, data_path: str | None = None,
           evaluate: bool = True, region_from: str | None = None, warn=None, deadband: str = "model",
           other_robot: bool = False) -> dict:
    """warn: called with one line when the model has no region (and none is given); silent when None.
    deadband: "model" (the model file's lambda) or "paper" (deadband_for). other_robot: --data or --region-from
    may be of another robot than the model's (train.check_robot_identity); the summary's "other_robot" says how.
    The blob names the model's training robot (host.plant.robot_id)."""
    from host.learn.train import model_robot
    from host.plant import robot_id

    if Path(out_dir).resolve() == DEFAULT_OUT:  # the checkout's firmware/weights/; an installed package has none
        from host._checkout import checkout

        checkout("writes the firmware's compiled-in weights")
    model, file = load_model(model_path)
    if file["arch"] != "lstm":
        raise DataError(f"only LSTM models run on the firmware; '{model_path}' is a {file['arch']} model")
    if file["norm"].get("play_widths_mm"):
        raise DataError(f"'{model_path}' takes play-operator inputs (host train --play), which the firmware does not "
                        "compute yet; train without --play for the board")
    cables = cable_count(file["norm"])
    if cables not in Q.fx.FIRMWARE_CABLES:  # before anything else: every later step sizes arrays by the count
        raise DataError(f"a firmware build drives {Q.fx.FIRMWARE_CABLES[0]} to {Q.fx.FIRMWARE_CABLES[-1]} cables; "
                        f"'{model_path}' drives {cables}: such a model runs on the host only (host evaluate)")
    if file["hidden"] not in Q.fx.SUPPORTED_HIDDEN:
        raise DataError(f"the firmware runs LSTM-{'/'.join(map(str, Q.fx.SUPPORTED_HIDDEN))}; "
                        f"'{model_path}' has {file['hidden']} units")
    notes: list[str] = []
    region, region_source = training_region(file, region_from, warn, other_robot, notes)
    ranges, data = activation_ranges(file, model, data_path, evaluate, other_robot, notes)
    q = Q.quantize({**file, **deadband_for(file, deadband)}, model, ranges, region)
    trained_on = robot_id(model_robot(file))
    blob = wb.pack(q, trained_on)
    summary = {"model": str(model_path), "model_id": q.model_id.hex(), "robot_id": trained_on.hex(),
               "other_robot": notes, "hidden": q.hidden, "blob_bytes": len(blob),
               "blob_sha256": wb.digest(blob), "cell_frac": q.cell_frac, "head_frac": q.head_frac,
               "deadband_mN": [int(v) for v in q.lambda_mN],
               "deadband": {"adaptive": q.adaptive, "floor_mN": [int(v) for v in q.lam_floor_mN],
                            "ceiling_mN": [int(v) for v in q.lam_ceil_mN]},
               "tension_band_mN": [[int(a), int(b)] for a, b in zip(q.band_lo_mN, q.band_hi_mN, strict=True)],
               "activation_ranges": ranges,
               "region": None if region is None else {"lo_nm": [int(v) for v in q.region_lo_nm],
                                                      "hi_nm": [int(v) for v in q.region_hi_nm],
                                                      "faces": list(face_names(cables)), "source": region_source,
                                                      "quantile": region.get("quantile")},
               **Q.memory(q)}
    if evaluate and data is not None:
        summary["quantization"] = Q.quantization_report(file, model, q, Q.validation_pieces(data))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / BLOB_NAME).write_bytes(blob)
    brief = {k: summary[k] for k in ("model_id", "hidden", "blob_bytes", "cell_frac", "head_frac", "deadband_mN")}
    (out / HEADER_NAME).write_text(wb.header_text(blob, brief))
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
    return summary
