"""`host train`, `compare`, `plot`, `evaluate`, `export-onnx` and `export-weights`: models from recordings."""

from __future__ import annotations

import sys
from pathlib import Path

from host.learn.widths import PLAY_WIDTHS_MM
from host.cli.common import (DECAY, OFFSET_SECONDS, RELATIVE_NOISE, SEED, THREADS, UserError, _load_model_for,
                             _make_plant, _model_file, _model_out, _named_plant, _other_robot_notes, _output_dir,
                             _positive, _probe_file, _robot_config, _warn, _writable_file, other_robot_arg, plant_arg,
                             robot_config_arg)


def cmd_train(args) -> int:
    from host.learn.train import (DataError, DeviceError, TrainConfig, load_dataset, resolve_device,
                                  rest_points_warning, scaled_recipe, train, training_warnings)

    cfg = TrainConfig(arch=args.arch, hidden=args.hidden, seq=args.seq, epochs=args.epochs or 120, batch=args.batch or 16,
                      optimizer=args.optimizer, lr=args.lr, seed=args.seed, threads=args.threads, ema=args.ema,
                      deadband=args.deadband, state_noise=args.state_noise,
                      play_widths_mm=_play_widths(args.play, args.arch))
    if args.ema is not None and not 0.0 <= args.ema < 1.0:
        raise UserError(f"--ema must be in [0, 1), got {args.ema}")
    try:
        device = resolve_device(args.device)  # before anything is loaded or created
    except DeviceError as exc:
        raise UserError(str(exc)) from None
    out = _model_out(args.out)
    ckpt = out.with_suffix(".ckpt")  # where train() checkpoints every epoch
    if args.resume and args.overwrite:
        raise UserError("give --resume or --overwrite, not both")
    if args.resume and not ckpt.exists():
        raise UserError(f"--resume: there is no checkpoint '{ckpt}' to continue from (one is written every epoch "
                        "and removed when training finishes)")
    if not args.resume and not args.overwrite:  # hours of training are not replaced by accident
        if out.exists():
            raise UserError(f"--out: model file '{out}' exists; give --overwrite to replace it, or another --out")
        if ckpt.exists():
            raise UserError(f"--out: '{ckpt}' holds an unfinished run; give --resume to continue it, or --overwrite "
                            "to start afresh")
    with _output_dir(out.parent if str(out.parent) else Path(".")):
        _probe_file(out, "--out")  # before an epoch is spent
        try:
            data = load_dataset(args.data)
            for w in data.warnings:
                print(f"host: warning: {w}", file=sys.stderr)
            independent = [load_dataset(path, min_seconds=0.0) for path in args.independent]
            # the same recording and flags give the same recipe, so a resumed run matches its checkpoint
            cfg, recipe = scaled_recipe(cfg, data, args.epochs is not None, args.ema is not None,
                                        args.batch is not None)
            if not args.quiet:
                print(f"recipe for this recording: {recipe}", file=sys.stderr)
            for line in training_warnings(cfg, data):
                _warn(line)
            from host.fixedpoint.spec import SUPPORTED_HIDDEN

            if cfg.arch == "lstm" and cfg.hidden not in SUPPORTED_HIDDEN:
                _warn(f"the firmware runs LSTM-{'/'.join(map(str, SUPPORTED_HIDDEN))}: an LSTM-{cfg.hidden} trains and "
                      "scores here, but host export-weights will refuse it")
            few_rests = rest_points_warning(data) if cfg.deadband != "paper" else None
            if few_rests:  # counted before the run, not found in the model file after it
                _warn(few_rests)
            file = train(cfg, data, out, resume=args.resume, progress=not args.quiet, independent=independent,
                         device=device.type)
        except DataError as exc:
            raise UserError(str(exc)) from None
    v = file["validation"]
    print(f"{cfg.arch}-{cfg.hidden} seq {cfg.seq}: validation MAE streaming {v['streaming']['mae_N']:.3f} N "
          f"({v['streaming']['mae_kg']:.4f} kg), windowed {v['windowed']['mae_N']:.3f} N; "
          f"deadband {_deadband_text(file['deadband'], file['deadband_N'])}; "
          f"{file['train_seconds']:.0f} s" + (f" on {device.type}" if device.type != "cpu" else ""))
    for other in file["independent_validation"]:
        print(f"independent recording {other['recording']['path']}: streaming MAE {other['mae_N']:.3f} N "
              f"({other['mae_N'] / v['streaming']['mae_N']:.2f}x the validation block)")
    print(f"wrote {out}")
    return 0


def _play_widths(text: str | None, arch: str) -> tuple:
    """--play's widths (mm), each positive and finite; () without --play."""
    if text is None:
        return ()
    if arch not in ("lstm", "gru"):
        raise UserError(f"--play is for the recurrent models (lstm, gru), not --arch {arch}")
    try:
        widths = tuple(float(w) for w in text.split(","))
    except ValueError:
        raise UserError(f"--play takes widths in mm separated by commas, e.g. 0.05,0.2,0.5,1.0, not '{text}'") from None
    if not widths or not all(0.0 < w < 100.0 for w in widths):
        raise UserError(f"--play widths must be between 0 and 100 mm, not '{text}'")
    return widths


def _deadband_text(deadband: dict, lambda_N) -> str:
    """The deadband in one phrase: its fixed lambda, or the range an uncertainty deadband moves in."""
    if deadband.get("method") == "uncertainty":
        return ("follows the model between " + ", ".join(f"{a:.2f}-{b:.2f}" for a, b in
                                                         zip(deadband["floor_N"], deadband["ceiling_N"], strict=True))
                + " N (uncertainty)")
    return f"{', '.join(f'{x:.2f}' for x in lambda_N)} N ({deadband.get('method')})"


def cmd_deadband(args) -> int:
    """Size a trained model's deadband again on its own training recording, by another method, without retraining."""
    import torch

    from host.learn.train import (DataError, load_dataset, load_model, rest_ticks, same_recording, size_deadband,
                                  tension_band)
    from host.learn.uncertainty import coverage_report

    _model_file(args.model)
    out = Path(args.model) if args.out is None else _model_out(args.out)
    if out.exists() and not args.overwrite:
        raise UserError(f"'{out}' exists; give --overwrite to replace it, or another --out")
    try:
        model, file = load_model(args.model)
        data = load_dataset(args.data)
        trained_on = file["data"]
        if not same_recording(trained_on, data.identity):  # its validation block must be the one training held out
            raise DataError(f"'{args.data}' is not the recording '{args.model}' was trained on: the deadband is "
                            "calibrated on that recording's validation block, which training never saw")
        data.norm = file["norm"]
        independent = [load_dataset(path, min_seconds=0.0) for path in args.independent]
        deadband = size_deadband(args.method, model, data, file["validation"])
        reports = [coverage_report(model, deadband, other, file["norm"], rest_ticks(other)) for other in independent]
    except DataError as exc:
        raise UserError(str(exc)) from None
    file.update(deadband=deadband, deadband_N=deadband["lambda_N"], tension_band_N=tension_band(data))
    if reports:
        file["deadband"]["independent"] = reports
    with _output_dir(out.parent if str(out.parent) else Path(".")):
        torch.save(file, out)
    print(f"deadband {_deadband_text(deadband, deadband['lambda_N'])}")
    for r in reports:
        print(f"on {r['recording']}: {', '.join(f'{100 * c:.2f} %' for c in r['rest_coverage'])} of "
              f"{r['rest_ticks']} rest ticks covered (stated {100 * deadband.get('quantile', 0):.1f} %); lambda at "
              f"rest median {', '.join(f'{v:.2f}' for v in r['rest_lambda_median_N'])} N")
    print(f"wrote {out}")
    return 0


def cmd_compare(args) -> int:
    import tempfile

    from host.cli.cluster import _joined, check_only, engine_from
    from host.learn.compare import markdown_table, run_compare, write_outputs
    from host.learn.train import DataError, load_dataset

    check_only(args.only)  # a typo would otherwise train nothing, or everything
    _writable_file(Path(args.json))
    engine = engine_from(args, "host compare")  # None: one row after another here, without Ray
    if engine is not None and args.threads < 1:
        raise UserError("--threads must be at least 1 with --workers or --address: each job gets that many CPUs")
    try:
        data = load_dataset(args.data)
        with tempfile.TemporaryDirectory() as tmp:
            if engine is None:
                result = run_compare(data, Path(tmp), epochs_scale=args.epochs_scale, only=args.only, seed=args.seed,
                                     threads=args.threads, progress=not args.quiet)
            else:
                with _joined(engine):
                    result = run_compare(data, Path(tmp), epochs_scale=args.epochs_scale, only=args.only,
                                         seed=args.seed, threads=args.threads, progress=False, engine=engine,
                                         on_row=None if args.quiet else _row_line)
    except DataError as exc:
        raise UserError(str(exc)) from None
    result["command"] = "host " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("host") else None
    png = write_outputs(result, Path(args.json))
    print(markdown_table(result))
    print(f"wrote {args.json}, {png}")
    return 0


def _row_line(row: dict) -> None:
    print(f"{row['label']}: {row['mae_N']:.3f} N in {row['train_seconds']:.0f} s", file=sys.stderr)


def cmd_plot_predictions(args) -> int:
    from host.learn.plots import plot_predictions
    from host.learn.train import DataError

    try:
        model, file, data = _load_model_for(args.model, args.recording, args.other_robot)
        numbers = plot_predictions(model, file, data, Path(args.out), seconds=args.seconds, start=args.start)
    except (DataError, ValueError) as exc:
        raise UserError(str(exc)) from None
    print(f"MAE over the plotted span {numbers['span_errors']['mae_N']:.3f} N; wrote {args.out}")
    return 0


def cmd_export_onnx(args) -> int:
    from host.learn.onnx import export, parity
    from host.learn.train import DataError

    try:
        model, file, data = _load_model_for(args.model, args.data, args.other_robot)
    except DataError as exc:
        raise UserError(str(exc)) from None
    path = export(model, file, args.out)
    print(f"wrote {path}")
    if data is not None:
        a, b = data.validation[0]
        diff = parity(model, file, path, data.commands[a:min(b, a + args.check_ticks)])
        print(f"onnxruntime vs PyTorch over {min(b - a, args.check_ticks)} validation ticks: max |diff| {diff:.2e} N")
        if diff > 1e-4:
            raise UserError(f"ONNX parity {diff:.2e} N exceeds 1e-4 N")
    return 0


def _compiled_in_folder(model: str, out: Path | None) -> Path:
    """Where an export goes: `out`, or with None (--firmware) the folder the builds of the model's cable count
    compile in (platformio.ini). A model never goes into the compiled-in folder of builds of another count: they
    would then boot with no model at all."""
    from host.firmware.pio import ENV_CABLES, compiled_weights_dir
    from host.learn.train import DataError, cable_count, load_model

    try:
        cables = cable_count(load_model(model)[1]["norm"])
    except DataError as exc:
        raise UserError(str(exc)) from None
    try:
        folders = {n: compiled_weights_dir(n).resolve() for n in ENV_CABLES}
    except ImportError:  # an install without the firmware extra (PlatformIO) builds no firmware to protect
        if out is None:
            raise
        return out
    if out is None:
        if cables not in folders:
            raise UserError(f"--firmware: no firmware build of {cables} cables compiles weights in (platformio.ini's "
                            f"envs drive {' and '.join(map(str, ENV_CABLES))}); export with --out")
        return folders[cables]
    for n, folder in folders.items():
        if out.resolve() == folder and n != cables:
            raise UserError(f"'{out}' holds the compiled-in model of the {n}-cable builds, and '{model}' drives "
                            f"{cables} cables: --firmware writes it where its own builds look")
    return out


def cmd_export_weights(args) -> int:
    from host.fixedpoint.export import export

    _model_file(args.model)
    out = _compiled_in_folder(args.model, None if args.firmware else Path(args.out))
    with _output_dir(out):
        summary = export(args.model, out, args.data, evaluate=not args.no_eval, region_from=args.region_from,
                         deadband=args.deadband, warn=_warn, other_robot=args.other_robot)
    _other_robot_notes(summary["other_robot"])
    print(f"LSTM-{summary['hidden']} -> {out}: weights.bin ({summary['blob_bytes']} bytes, sha256 "
          f"{summary['blob_sha256']}), default_weights.h, weights.json; cell Q{31 - summary['cell_frac']}."
          f"{summary['cell_frac']}, deadband {summary['deadband_mN']} mN")
    qr = summary.get("quantization")
    if qr:
        peer = qr.get("peer_over_float")
        print(f"validation MAE over {qr['points']} points: float {qr['float']['mae_N']:.4f} N, fixed point "
              f"{qr['fixed']['mae_N']:.4f} N ({qr['fixed_over_float']:.4f}x)"
              + (f", PyTorch dynamic int8 {qr['peer_torch_dynamic_int8']['mae_N']:.4f} N ({peer:.4f}x)" if peer else ""))
    return 0


def cmd_evaluate(args) -> int:
    import time

    import torch

    from host.learn import evaluate as E
    from host.learn.train import DataError

    simulated = "--suite or --load"
    if args.suite and args.load:
        raise UserError("give --suite or --load, not both")
    if (args.suite or args.load) and args.recordings:
        raise UserError(f"give recordings or {simulated}, not both")
    if not (args.suite or args.load) and not args.recordings:
        raise UserError(f"give one or more recordings to score the model on, or {simulated}")
    if args.robot_config and not (args.suite or args.load):
        raise UserError(f"--robot-config applies to {simulated} only; a recording carries its own robot configuration")
    if args.plant and not (args.suite or args.load):
        raise UserError(f"--plant applies to {simulated} only; a recording carries its own robot")
    named = _named_plant(args, "--robot-config")
    _model_file(args.model)
    for out in (args.json, args.png):
        if out:
            _writable_file(Path(out))
    torch.set_num_threads(1)  # a batch-1 LSTM gains nothing from more threads, and the machine is shared
    started = time.perf_counter()
    if args.load:
        from host.experiments import load as L

        override = _robot_config(args) if args.robot_config else None
        try:
            numbers = L.run_for_model(args.model, seeds=args.seeds, robot_config=override,
                                      plant=(lambda seed: _make_plant(named, seed)) if named else None,
                                      other_robot=args.other_robot)
        except DataError:
            raise
        except (L.LoadError, ValueError) as exc:
            raise UserError(f"--load: {str(exc).splitlines()[0]}") from None
        _other_robot_notes([numbers["other_robot"]])
        print(L.table(numbers))
    elif args.suite:
        override = _robot_config(args) if args.robot_config else None
        try:
            result = E.run_suite(args.model, seeds=args.seeds, robot_config=override,
                                 plant=(lambda seed: _make_plant(named, seed)) if named else None,
                                 other_robot=args.other_robot)
        except DataError:
            raise
        except ValueError as exc:  # a plant that refuses the suite's commands
            raise UserError(f"--plant: {exc}") from None
        numbers = result.numbers
        _other_robot_notes([numbers["robot"]["other_robot"]])
        print(E.suite_table(numbers))
    else:
        numbers = E.evaluate_recordings(args.model, args.recordings, other_robot=args.other_robot)
        print(E.recordings_table(numbers))
        for r in numbers["recordings"]:
            what = ("an independent recording, scored whole" if r["independent"]
                    else "the model's training recording: only its validation block is scored")
            print(f"{r['recording']}: {what}")
            for line in r["warnings"]:
                print(f"host: warning: {line}", file=sys.stderr)
    numbers["wall_seconds"] = time.perf_counter() - started
    if args.json:
        E.write_json(numbers, args.json)
        print(f"wrote {args.json}")
    if args.png:
        if args.load:
            L.plot(numbers, args.png)
        elif args.suite:
            E.plot_suite(result, args.png)
        else:
            E.plot_recordings(numbers, args.png)
        print(f"wrote {args.png}")
    return 0


def register(sub) -> None:
    """Adds this group's commands to `host`'s subcommands."""
    tr = sub.add_parser("train", help="train a tension predictor on a recording")
    tr.add_argument("--data", required=True, help="recording directory")
    tr.add_argument("--arch", choices=("lstm", "gru", "cnn", "mlp", "window-mlp"), default="lstm",
                    help="model architecture; the firmware runs lstm")
    tr.add_argument("--hidden", type=_positive(int), default=64, help="LSTM/GRU units, or CNN kernel size")
    tr.add_argument("--seq", type=_positive(int), default=200, help="TBPTT chunk / window length in ticks")
    tr.add_argument("--epochs", type=_positive(int), default=None, help="passes over the training block (default: "
                    "120, more on a recording too short for 10 000 weight updates in 120)")
    tr.add_argument("--batch", type=_positive(int), default=None, help="parallel streams (default: 16, fewer on a "
                    "recording too short for 16 streams of 20 chunks)")
    tr.add_argument("--optimizer", choices=("adam", "sgd"), default="adam",
                    help="adam (default: lr 3e-3, cosine decay) or the paper's sgd (momentum 0.9, lr 0.005)")
    tr.add_argument("--lr", type=_positive(float), default=None,
                    help="learning rate (default: 3e-3 with adam, 0.005 with sgd)")
    tr.add_argument("--seed", type=SEED, default=0, help="seed of the initial weights and of the training streams")
    tr.add_argument("--threads", type=THREADS, default=0, help="torch threads; 0: torch's own choice")
    tr.add_argument("--ema", type=DECAY, default=None, help="keep an exponential moving average of the weights with "
                    "this decay per update and save it; 0: off (default with adam: an average over 2 %% of the updates, at most "
                    "1000, i.e. 0.999 on long recordings; off with sgd)")
    tr.add_argument("--deadband", choices=("uncertainty", "rest", "paper"), default="uncertainty",
                    help="lambda per cable: uncertainty (default: a head that predicts the model's own error, "
                         "calibrated so that lambda covers 99.9 %% of the validation block's rest error, between a "
                         "floor and the rest value; it follows the model tick by tick), rest (the 99.9 %% quantile "
                         "of the error while standing still, power-on included) or paper (1.25 x the validation MAE, "
                         "Sec. IV)")
    tr.add_argument("--play", nargs="?", const=",".join(map(str, PLAY_WIDTHS_MM)), default=None, metavar="MM,MM,...",
                    help="feed the LSTM the play (backlash) operators of each command at these widths too (default "
                         f"widths {','.join(map(str, PLAY_WIDTHS_MM))} mm); such a model does not run on the board yet")
    tr.add_argument("--state-noise", type=RELATIVE_NOISE, default=0.05, metavar="S",
                    help="relative noise on the carried LSTM state at each chunk boundary, so the model forgets a "
                         "perturbation rather than carrying it (default %(default)s)")
    tr.add_argument("--independent", action="append", default=[], metavar="REC",
                    help="another recording of the same robot (e.g. another seed), scored whole beside the "
                         "validation block; repeatable")
    tr.add_argument("--resume", action="store_true", help="continue the unfinished run checkpointed in OUT.ckpt")
    tr.add_argument("--overwrite", action="store_true", help="replace an existing model file OUT.pt (and start "
                    "afresh over an unfinished run's OUT.ckpt)")
    tr.add_argument("--out", required=True, help="model file, e.g. models/lstm64 (.pt is added unless the name "
                    "ends in it)")
    tr.add_argument("--device", choices=("auto", "cpu", "cuda"), default="cpu",
                    help="where the weights are updated: cpu, cuda (a GPU; needs torch's CUDA build, see "
                         "docs/installation.md) or auto (cuda where torch sees one, else cpu)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train)
    cmp_ = sub.add_parser("compare", help="the paper's Table I on a recording, with baselines and the noise floor")
    cmp_.add_argument("--data", required=True, help="recording directory")
    cmp_.add_argument("--json", required=True, metavar="PATH", help="results as JSON (a bar chart .png beside it)")
    cmp_.add_argument("--epochs-scale", type=_positive(float), default=1.0, help="scale every row's epochs")
    cmp_.add_argument("--only", nargs="*", metavar="ROW", help="train only these rows, each matched whole: a "
                      "label ('LSTM-64 (seq 200)'), a name ('LSTM-64': both seqs) or an architecture ('mlp', "
                      "'window-mlp'); default: every row")
    cmp_.add_argument("--seed", type=SEED, default=0, help="training seed of every row")
    cmp_.add_argument("--threads", type=THREADS, default=1, help="torch threads; 0: torch's own choice")
    cmp_.add_argument("--quiet", action="store_true", help="no progress bars")
    from host.cli.cluster import cluster_args

    cluster_args(cmp_, "rows", "one after another, without Ray; either way the same seed gives the same rows")
    cmp_.set_defaults(func=cmd_compare)
    plot = sub.add_parser("plot", help="figures").add_subparsers(dest="plot_command", required=True)
    pp = plot.add_parser("predictions", help="recorded and predicted tension over time (paper Fig. 3)")
    pp.add_argument("model", help="a model file (.pt, from host train)")
    pp.add_argument("recording", help="recording directory; its validation block is plotted")
    pp.add_argument("--out", required=True, help="PNG path (numbers go to the .json beside it)")
    pp.add_argument("--seconds", type=_positive(float), default=60.0, help="span to plot, in seconds")
    pp.add_argument("--start", type=OFFSET_SECONDS, default=0.0, help="seconds into the validation block")
    other_robot_arg(pp)
    pp.set_defaults(func=cmd_plot_predictions)
    ex = sub.add_parser("export-onnx", help="export the float model to ONNX and check it against PyTorch")
    ex.add_argument("model", help="a model file (.pt, from host train)")
    ex.add_argument("--out", required=True, help="the .onnx file to write")
    ex.add_argument("--data", help="recording whose validation block is used for the parity check")
    ex.add_argument("--check-ticks", type=_positive(int), default=2000, help="validation ticks the parity check "
                    "runs over")
    other_robot_arg(ex)
    ex.set_defaults(func=cmd_export_onnx)
    db = sub.add_parser("deadband", help="size a trained model's deadband again on its training recording "
                        "(uncertainty, rest or paper), without retraining")
    db.add_argument("model", help="a model file (.pt, from host train)")
    db.add_argument("--data", required=True, metavar="REC", help="the recording the model was trained on")
    db.add_argument("--method", choices=("uncertainty", "rest", "paper"), default="uncertainty",
                    help="as host train --deadband (default %(default)s)")
    db.add_argument("--independent", action="append", default=[], metavar="REC",
                    help="another recording of the same robot to check the coverage on; repeatable")
    db.add_argument("--out", default=None, help="the new model file (default: the model file itself, with --overwrite)")
    db.add_argument("--overwrite", action="store_true", help="replace an existing --out (or the model file)")
    db.set_defaults(func=cmd_deadband)
    ew = sub.add_parser("export-weights", help="quantize a trained LSTM for the firmware: weight blob + C++ header")
    ew.add_argument("model", help="a trained LSTM model file (.pt, from host train)")
    where = ew.add_mutually_exclusive_group()
    # outside the tracked tree by default: a trial export must not change the firmware's compiled-in model
    where.add_argument("--out", default=str(Path("out") / "weights"),
                       help="directory for weights.bin, default_weights.h, weights.json")
    where.add_argument("--firmware", action="store_true", help="write into the folder the firmware builds of the "
                       "model's cable count compile in instead (platformio.ini: firmware/weights/ for 3 cables, "
                       "models/two-segment/ for 6): the tracked default weights (regenerate them on purpose only)")
    ew.add_argument("--data", help="recording to calibrate on and to measure the quantization cost with")
    ew.add_argument("--region-from", metavar="REC", help="recording whose commands bound the region the firmware's "
                    "controller stays in (default: the model file's own region; without one, unbounded)")
    ew.add_argument("--no-eval", action="store_true", help="skip measuring the quantization cost")
    ew.add_argument("--deadband", choices=("model", "fixed", "paper"), default="model",
                    help="lambda in the blob: the model file's own (default; host train --deadband chose it), fixed "
                         "(the model's fixed rest value, even where it has an uncertainty head) or the paper's 1.25 x "
                         "validation MAE per cable")
    other_robot_arg(ew)
    ew.set_defaults(func=cmd_export_weights)
    ev = sub.add_parser("evaluate", help="score a model on recordings (independent ones whole), or on a built-in "
                        "suite of open-loop scenarios on the simulator")
    ev.add_argument("model", help="a model file (.pt, from host train)")
    ev.add_argument("recordings", nargs="*", metavar="REC", help="recordings to score on (not with --suite)")
    ev.add_argument("--suite", action="store_true", help="Fig. 2 ramps, steps, chirps, common-mode and two-cable "
                    "moves, rests, inside the model's training region, on the simulated robot")
    ev.add_argument("--load", action="store_true", help="how F_ext = F_meas - F_int reads sustained loads (tip "
                    "loads at rest and while moving, the insertion tube's contact) against the load's tension inside "
                    "the simulated robot, before and after direction-dependent gains fitted on other seeds")
    ev.add_argument("--seeds", type=_positive(int), default=3, help="robot seeds for --suite (default 3); for --load, "
                    "the seeds the gains are fitted on and as many others they are scored on")
    ev.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    ev.add_argument("--png", metavar="PATH", help="also draw the ratios to the validation MAE and the worst case")
    robot_config_arg(ev)
    plant_arg(ev, "the robot --suite runs on")
    other_robot_arg(ev)
    ev.set_defaults(func=cmd_evaluate)
